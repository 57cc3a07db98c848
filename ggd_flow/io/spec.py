"""Typed, validated views of what the ``ingest`` stage is configured with: a sequence's catalog
entry (:class:`SequenceSpec`) and the ``params.ingest`` block (:class:`IngestConfig`).

This is the one place that knows the source kinds and their keys; the catalog checks every
sequence entry with :func:`check_catalog_entry` when it loads (through the pipeline's hook).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from ggd_flow.config import did_you_mean, reject_unknown_keys
from ggd_flow.errors import CatalogError
from ggd_flow.io.camera import is_camera_name

_COMMON_KEYS = frozenset({"source", "path", "camera", "resolution"})
_PIPELINE_KEYS = frozenset({"params", "description", "split", "tags"})
"""Keys of a sequence entry that the engine or later stages read; ingest accepts and ignores them."""

SOURCE_KEYS: dict[str, frozenset[str]] = {
    "tum": _COMMON_KEYS,
    "bonn": _COMMON_KEYS,
    "wildslam": _COMMON_KEYS | {"fps"},
    "images": _COMMON_KEYS | {"fps"},
    "video": _COMMON_KEYS | {"fps"},
    "davis": _COMMON_KEYS | {"sequence", "fps", "paste"},
}
"""Catalog keys each source accepts (besides the pipeline keys). ``toy`` passes every other key
to the toy generator, which validates them."""

_REQUIRED_KEYS = {"tum": ("path",), "bonn": ("path",), "wildslam": ("path",), "images": ("path",), "video": ("path",), "davis": ("path", "sequence")}

DAVIS_DEFAULT_FPS = 24.0
"""DAVIS clips were recorded at 24 frames per second; used for timestamps unless ``fps`` is given."""


def _is_pixel_count(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value > 0


def _resolution(value: object, where: str) -> int | tuple[int, int] | None:
    if value is None:
        return None
    if _is_pixel_count(value):
        return value
    if isinstance(value, (list, tuple)) and len(value) == 2 and all(_is_pixel_count(v) for v in value):
        return int(value[0]), int(value[1])
    raise CatalogError(f"{where}: resolution must be the long side in pixels (e.g. 320), [height, width], or null for the original size; got {value!r}")


@dataclass(frozen=True)
class SequenceSpec:
    """A sequence's catalog entry, checked for its source kind."""

    seq: str
    """Sequence name (for error messages)."""
    source: str
    """One of ``tum bonn wildslam images video davis toy``."""
    path: Path | None = None
    """The raw data: sequence folder, image folder, video file or DAVIS root (absolute)."""
    camera: str | None = None
    """``auto``, a known camera name or a camera file (absolute once the catalog has loaded); None:
    ``camera.yaml`` next to the data or the source's default."""
    resolution: object = "unset"
    """The entry's own resolution (overrides ``ingest.resolution``); ``"unset"`` when absent."""
    sequence: str | None = None
    """DAVIS sequence name (folder under ``JPEGImages/480p``)."""
    fps: float | None = None
    """Frame rate for timestamps when the source has none (video, numbered images, DAVIS)."""
    toy_options: dict = field(default_factory=dict)
    """For ``toy``: the generator's keys (seed, frames, size, movers, ...)."""
    paste: dict | None = None
    """For ``davis``: DAVIS objects pasted onto the sequence, which ingest then generates into the data
    directory (``objects``: the DAVIS sequences to take them from, one object each; ``coverage``, ``drift``,
    ``seed``, ...: :func:`ggd_flow.io.composite.paste_config`); None: the sequence as it is. Without ``path``
    such an entry reads the DAVIS root of the catalog's ``davis_<sequence>`` entry, so the root stays one
    setting."""

    @classmethod
    def from_entry(cls, entry: dict, seq: str) -> "SequenceSpec":
        where = f"catalog sequence '{seq}'"
        if not isinstance(entry, dict):
            raise CatalogError(f"{where}: expected a mapping with a 'source' key, got {type(entry).__name__}")
        source = entry.get("source")
        known = sorted(SOURCE_KEYS) + ["toy"]
        if source not in known:
            raise CatalogError(f"{where}: key 'source' is {source!r}; use one of {', '.join(known)}")
        toy_options = {}
        if source == "toy":
            toy_options = {k: v for k, v in entry.items() if k not in _COMMON_KEYS | _PIPELINE_KEYS}
        else:
            allowed = SOURCE_KEYS[source]
            unknown = sorted(set(entry) - allowed - _PIPELINE_KEYS)
            if unknown:
                raise CatalogError(
                    f"{where}: key '{unknown[0]}' is not used by source '{source}'; allowed keys: {', '.join(sorted(allowed))}"
                    + did_you_mean(unknown[0], allowed)
                )
            for key in _REQUIRED_KEYS[source]:
                if key == "path" and entry.get("paste") is not None:
                    continue  # a pasted composite may take the DAVIS root of the catalog's davis_<sequence> entry
                if entry.get(key) in (None, ""):
                    raise CatalogError(f"{where}: source '{source}' needs key '{key}' (see docs/ingest.md)")
        camera = entry.get("camera")
        if camera is not None and (not isinstance(camera, str) or not camera):
            raise CatalogError(f"{where}: key 'camera' must be auto, a known camera name or a file path, got {camera!r}")
        fps = entry.get("fps")
        if fps is not None and (isinstance(fps, bool) or not isinstance(fps, (int, float)) or fps <= 0):
            raise CatalogError(f"{where}: key 'fps' must be a positive number, got {fps!r}")
        sequence = entry.get("sequence")
        if sequence is not None and not isinstance(sequence, str):
            raise CatalogError(f"{where}: key 'sequence' must be a DAVIS sequence name, got {sequence!r}")
        resolution = _resolution(entry["resolution"], where) if "resolution" in entry else "unset"
        paste = entry.get("paste")
        if paste is not None:
            from ggd_flow.io.composite import paste_config  # only for entries that paste (it loads OpenCV)

            paste_config(paste, where)
        path = entry.get("path")
        return cls(
            seq=seq,
            source=source,
            path=None if path in (None, "") else Path(path),
            camera=camera,
            resolution=resolution,
            sequence=sequence,
            fps=None if fps is None else float(fps),
            toy_options=toy_options,
            paste=paste,
        )


@dataclass(frozen=True)
class IngestConfig:
    """The ``params.ingest`` block."""

    resolution: int | tuple[int, int] | None = 320
    """Long side of the stored frames in pixels (smaller footage is not enlarged), or
    ``[height, width]``, or None for the original size. A sequence's own ``resolution:`` key
    overrides it."""
    assoc_max_dt: float = 0.02
    """Seconds: the largest time difference accepted when associating depth, masks and ground
    truth with frame timestamps (TUM ``associate.py``'s default)."""
    skip_bad_frames: bool = False
    """True: drop unreadable or uncovered frames and record them in the manifest instead of failing."""

    @classmethod
    def from_params(cls, params: dict, spec: SequenceSpec | None = None) -> "IngestConfig":
        where = "params.ingest"
        reject_unknown_keys(cls, params, where)
        resolution = _resolution(params.get("resolution", cls.resolution), f"{where}.resolution")
        if spec is not None and spec.resolution != "unset":
            resolution = spec.resolution
        max_dt = params.get("assoc_max_dt", cls.assoc_max_dt)
        if isinstance(max_dt, bool) or not isinstance(max_dt, (int, float)) or max_dt <= 0:
            raise CatalogError(f"{where}.assoc_max_dt must be a positive number of seconds, got {max_dt!r}")
        skip = params.get("skip_bad_frames", cls.skip_bad_frames)
        if not isinstance(skip, bool):
            raise CatalogError(f"{where}.skip_bad_frames must be true or false, got {skip!r}")
        return cls(resolution=resolution, assoc_max_dt=float(max_dt), skip_bad_frames=skip)


def pasted_sequences(entry: dict) -> list[str]:
    """The DAVIS sequences a pasted composite's catalog entry is made of, background first (its
    ``sequence``, then ``paste.objects``); empty for any other entry."""
    if entry.get("source") != "davis" or not isinstance(entry.get("paste"), dict):
        return []
    return [str(entry.get("sequence")), *map(str, entry["paste"].get("objects") or [])]


def davis_root(entry: dict, sequences: dict) -> str | None:
    """The DAVIS root a ``davis`` catalog entry reads: its ``path``, or for a pasted composite without one
    the ``path`` of the catalog's ``davis_<sequence>`` entry (``sequences``: the catalog's entries); None
    when neither is there."""
    if entry.get("path"):
        return str(entry["path"])
    if entry.get("paste") is None:
        return None
    return (sequences.get(f"davis_{entry.get('sequence')}") or {}).get("path") or None


def _absolute(value: str, folder: Path) -> str:
    path = Path(os.path.expanduser(value))
    return str(path if path.is_absolute() else (folder / path).resolve())


def check_catalog_entry(seq: str, entry: dict, folder: Path) -> dict:
    """A catalog sequence entry, checked as :meth:`SequenceSpec.from_entry` does, with its relative
    ``path`` and ``camera`` file (any ``camera:`` that is not ``auto`` or a known name) made absolute
    against ``folder``, the folder of the catalog file that declares it. Raises CatalogError naming
    the key at fault."""
    if not isinstance(entry, dict):
        raise CatalogError(f"catalog sequence '{seq}': expected a mapping with a 'source' key, got {type(entry).__name__}")
    entry = dict(entry)
    if entry.get("path"):
        entry["path"] = _absolute(str(entry["path"]), folder)
    if isinstance(entry.get("camera"), str) and entry["camera"] and not is_camera_name(entry["camera"]):
        entry["camera"] = _absolute(entry["camera"], folder)
    SequenceSpec.from_entry(entry, seq)
    return entry
