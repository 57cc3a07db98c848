"""Fingerprints: stable hashes of parameters and of raw source files.

Raw files are content-hashed once and remembered by (path, size, mtime) in a small JSON cache,
so a re-run only stats them.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any


def stable_hash(value: Any) -> str:
    """sha256 of the canonical JSON of ``value`` (dict keys sorted)."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def file_sha256(path: Path, chunk_bytes: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(chunk_bytes):
            digest.update(block)
    return digest.hexdigest()


class FileHashCache:
    """Content hashes of files, cached by (size, mtime_ns) in ``cache_path``."""

    def __init__(self, cache_path: Path):
        self.cache_path = cache_path
        self._entries: dict[str, list] | None = None
        self._dirty = False

    def _load(self) -> dict[str, list]:
        if self._entries is None:
            try:
                self._entries = json.loads(self.cache_path.read_text())
            except (OSError, ValueError):
                self._entries = {}
        return self._entries

    def file_hash(self, path: Path) -> str:
        entries = self._load()
        stat = path.stat()
        key = str(path.resolve())
        cached = entries.get(key)
        if cached and cached[0] == stat.st_size and cached[1] == stat.st_mtime_ns:
            return cached[2]
        digest = file_sha256(path)
        entries[key] = [stat.st_size, stat.st_mtime_ns, digest]
        self._dirty = True
        return digest

    def files_hash(self, paths: list[Path]) -> str:
        """One hash over the contents and file names of all ``paths``; missing files hash as 'missing'.

        The folder is left out on purpose: a moved checkout, a git worktree or a weight file copied
        elsewhere is the same input, so it must not make the step's outputs stale."""
        files = [Path(p) for p in paths]
        parts = sorted([path.name, self.file_hash(path) if path.is_file() else "missing"] for path in files)
        return stable_hash(parts)

    def flush(self) -> None:
        if not self._dirty:
            return
        self.cache_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.cache_path.with_name(f".{self.cache_path.name}.tmp-{os.getpid()}")
        tmp.write_text(json.dumps(self._entries))
        os.replace(tmp, self.cache_path)
        self._dirty = False
