"""Planning and executing (stage, sequence) steps: fingerprints, freshness, atomic commits, manifests.

A step is up to date when its manifest exists, its fingerprint equals the expected one and its
required outputs exist. The fingerprint hashes the stage name, its code version, the parameters it
declares, the fingerprints of the steps that produce its inputs (chained, so big arrays are never
re-hashed), the content of its raw source files and, for readers, the sequence's catalog entry.

Commit protocol (crash-safe under SIGKILL at any point): outputs are written to hidden temporary
siblings; on success the old manifest is removed, each output is swapped into place, and the new
manifest is written last by an atomic rename. A step without a matching manifest is never trusted.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import socket
import threading
import time
import traceback
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any, Iterable

from ggd_flow import __version__
from ggd_flow.engine.catalog import Catalog, CatalogSpec, lookup, parameter_sources
from ggd_flow.engine.fingerprint import FileHashCache, stable_hash
from ggd_flow.engine.memory import keep_freed_memory
from ggd_flow.engine.stage import InputRef, Stage, StepContext, manifest_file, run_command
from ggd_flow.errors import CatalogError, GGDError, InputDataError, MissingInputError, NotImplementedStageError

StepKey = tuple[str, "str | None"]
"""(stage name, sequence name or None for global stages)."""

LIBRARIES = ("numpy", "torch", "zarr", "opencv-python-headless", "scikit-image", "scipy", "pyarrow", "dask")


def step_label(key: StepKey) -> str:
    return f"{key[0]}[{key[1]}]" if key[1] is not None else key[0]


class StepFailed(GGDError):
    """A step raised: the message names stage, sequence, frame and the command that resumes."""

    def __init__(self, key: StepKey, frame: int | None, cause: BaseException, detail: str = ""):
        stage, seq = key
        where = f"stage '{stage}'" + (f" failed for sequence '{seq}'" if seq else " failed")
        if frame is not None:
            where += f" at frame {frame}"
        super().__init__(f"{where}: {cause}\n{detail}fix the cause, then resume with: {run_command(*key)}")
        self.key = key
        self.frame = frame
        self.cause = cause

    def __reduce__(self):
        # Travels back from dask workers: rebuild from the final message, not the live cause.
        return (_rebuild_step_failed, (str(self), self.key, self.frame))


def _rebuild_step_failed(message: str, key: StepKey, frame: int | None) -> "StepFailed":
    failed = StepFailed.__new__(StepFailed)
    GGDError.__init__(failed, message)
    failed.key, failed.frame, failed.cause = key, frame, None
    return failed


@dataclass
class StepState:
    status: str
    """'fresh', 'stale' or 'missing'."""
    reasons: list[str] = field(default_factory=list)


@dataclass
class PlannedStep:
    key: StepKey
    reasons: list[str]


class Pipeline:
    """The stages bound to a catalog: step graph, fingerprints, states and execution."""

    def __init__(self, catalog: Catalog, stages: dict[str, Stage] | None = None):
        if stages is None:
            stages = catalog.hooks.load_stages()
        self.catalog = catalog
        self.stages = stages
        self.order = {name: index for index, name in enumerate(stages)}
        self.producers: dict[str, str] = {}
        for stage in stages.values():
            for output in stage.outputs:
                if output in self.producers:
                    raise CatalogError(f"dataset '{output}' is written by both '{self.producers[output]}' and '{stage.name}'")
                self.producers[output] = stage.name
                if output not in catalog.datasets:
                    raise CatalogError(f"stage '{stage.name}' writes dataset '{output}', which is not declared under 'datasets:' in the catalog")
        self.manifest_root = catalog.data_dir / "manifests"
        self.file_hashes = FileHashCache(self.manifest_root / ".file-hashes.json")
        self._expected: dict[StepKey, tuple[str, dict]] = {}
        self._parameters_checked: set[StepKey] = set()

    # -- the step graph ----------------------------------------------------------------------
    def applies(self, stage: Stage, seq: str | None) -> bool:
        if not stage.per_sequence:
            return seq is None
        return seq in self.catalog.sequences and (stage.applies_to is None or stage.applies_to(self.catalog.sequences[seq]))

    def steps_of(self, stage_name: str, seqs: Iterable[str]) -> list[StepKey]:
        stage = self.stages[stage_name]
        if not stage.per_sequence:
            return [(stage_name, None)]
        return [(stage_name, seq) for seq in seqs if self.applies(stage, seq)]

    def context(self, key: StepKey, temp_outputs: dict[str, Path] | None = None, threads: int = 0) -> StepContext:
        stage = self.stages[key[0]]
        seq = key[1]
        if key not in self._parameters_checked:  # before any stage hook reads them
            _refuse(CatalogError, "bad parameter value(s)", self.parameter_problems(key))
            self._parameters_checked.add(key)
        full = self.catalog.params_for(seq)
        declared: dict = {}
        for dotted in stage.params:
            value = lookup(full, dotted, where=f"parameters (stage '{stage.name}' declares '{dotted}')")
            node = declared
            parts = dotted.split(".")
            for part in parts[:-1]:
                node = node.setdefault(part, {})
            node[parts[-1]] = value
        return StepContext(
            stage=stage,
            seq=seq,
            catalog=self.catalog,
            params=declared,
            sequence=dict(self.catalog.sequences.get(seq, {})) if seq else {},
            temp_outputs=temp_outputs or {},
            threads=threads,
        )

    def parameter_problems(self, key: StepKey) -> list[str]:
        """One line per parameter of step ``key`` whose value its declaration refuses (the pipeline's
        ``check_parameters`` hook), with where the value was set."""
        found = self.catalog.hooks.parameter_problems(self.catalog.params_for(key[1]), self.stages[key[0]].params)
        if not found:
            return []
        sources = {dotted: source for dotted, _, source in parameter_sources(self.catalog, key[1])}
        base = Path(self.catalog.spec.files[0]).name

        def where(dotted: str) -> str:
            if dotted in sources:
                return f" (set in {sources[dotted]})"
            # A section checked as a whole: name the values in it that an overlay set.
            overlaid = [f"{k} in {source}" for k, source in sources.items() if k.startswith(dotted + ".") and source != base]
            return f" (set: {', '.join(overlaid)})" if overlaid else ""

        return [message + where(dotted) for dotted, message in found]

    def input_problems(self, key: StepKey) -> list[str]:
        """What the stage's ``check_inputs`` sees wrong with step ``key``'s inputs before it runs, one line each."""
        stage = self.stages[key[0]]
        if stage.check_inputs is None:
            return []
        return [f"{step_label(key)}: {problem}" for problem in stage.check_inputs(self.context(key))]

    def input_refs(self, key: StepKey) -> list[InputRef]:
        stage = self.stages[key[0]]
        refs = [InputRef(name, key[1]) for name in stage.inputs]
        refs += [InputRef(name, key[1], optional=True) for name in stage.optional_inputs]
        if stage.extra_inputs is not None:
            refs += list(stage.extra_inputs(self.context(key)))
        return refs

    def upstream(self, key: StepKey) -> list[tuple[InputRef, StepKey]]:
        out = []
        for ref in self.input_refs(key):
            producer = self.producers.get(ref.name)
            if producer is None:
                raise CatalogError(f"stage '{key[0]}' reads dataset '{ref.name}', which no stage writes")
            producer_stage = self.stages[producer]
            up = (producer, ref.seq if producer_stage.per_sequence else None)
            if not self.applies(producer_stage, up[1]):
                raise CatalogError(
                    f"{step_label(key)} needs '{ref.name}' for sequence '{ref.seq}', but stage '{producer}' "
                    "does not run for it (unknown sequence, or the stage skips this source)"
                )
            if self.order[producer] >= self.order[key[0]]:
                raise CatalogError(f"stage '{key[0]}' reads '{ref.name}' from the later stage '{producer}'")
            out.append((ref, up))
        return out

    # -- fingerprints and manifests ----------------------------------------------------------
    def manifest_path(self, key: StepKey) -> Path:
        return manifest_file(self.catalog.data_dir, key[0], key[1])

    def read_manifest(self, key: StepKey) -> dict | None:
        try:
            return json.loads(self.manifest_path(key).read_text())
        except (OSError, ValueError):
            return None

    def components(self, key: StepKey, actual_inputs: bool = False) -> dict:
        """What the fingerprint hashes. ``actual_inputs`` takes input fingerprints from the upstream
        manifests on disk (used when executing) instead of the expected ones (used for planning)."""
        stage = self.stages[key[0]]
        ctx = self.context(key)
        inputs = {}
        for ref, up in self.upstream(key):
            if actual_inputs:
                manifest = self.read_manifest(up)
                if manifest is None:
                    raise MissingInputError(
                        f"{step_label(key)} needs '{ref.name}' from stage '{up[0]}', which has not run"
                        + (f" for sequence '{up[1]}'" if up[1] else "")
                        + f"; run: {run_command(*up)}"
                    )
                inputs[f"{ref.name}@{ref.seq}"] = manifest["fingerprint"]
            else:
                inputs[f"{ref.name}@{ref.seq}"] = self.expected(up)[0]
        parts: dict[str, Any] = {"stage": stage.name, "version": stage.version, "params": ctx.params, "inputs": inputs}
        if stage.reads_sequence_config:
            # Parameter overrides are fingerprinted through "params", key by key.
            parts["sequence"] = {k: v for k, v in ctx.sequence.items() if k != "params"}
        if stage.fingerprint_extra is not None:
            parts["extra"] = stage.fingerprint_extra(ctx)
        if stage.source_files is not None:
            parts["sources"] = self.file_hashes.files_hash(stage.source_files(ctx))
        return parts

    def expected(self, key: StepKey) -> tuple[str, dict]:
        if key not in self._expected:
            parts = self.components(key)
            self._expected[key] = (stable_hash(parts), parts)
        return self._expected[key]

    def state(self, key: StepKey) -> StepState:
        stage = self.stages[key[0]]
        if not stage.implemented:
            return StepState("missing", ["not implemented yet"])
        fingerprint, parts = self.expected(key)
        manifest = self.read_manifest(key)
        outputs = [self.catalog.dataset(name, key[1]) for name in stage.outputs if name not in stage.optional_outputs]
        if manifest is None:
            if any(ds.exists() for ds in outputs):
                return StepState("stale", ["outputs without a manifest (an interrupted run?)"])
            return StepState("missing", ["never run"])
        reasons = []
        if manifest.get("fingerprint") != fingerprint:
            reasons = _differences(manifest.get("components", {}), parts)
        reasons += [f"output '{ds.filepath.name}' is missing" for ds in outputs if not ds.exists()]
        return StepState("stale", reasons) if reasons else StepState("fresh")

    # -- planning ----------------------------------------------------------------------------
    def plan(
        self,
        *,
        stage: str | None = None,
        only: str | None = None,
        from_stage: str | None = None,
        to_stage: str | None = None,
        seqs: list[str] | None = None,
        force: bool = False,
    ) -> tuple[list[PlannedStep], list[str]]:
        """Steps to run, in execution order, each with why; and notes (e.g. skipped placeholders)."""
        for name in (stage, only, from_stage, to_stage):
            if name is not None and name not in self.stages:
                raise CatalogError(f"unknown stage '{name}'; stages: {', '.join(self.stages)}")
        selected_seqs = self.catalog.select_sequences(seqs)
        notes: list[str] = []
        explicit = stage or only
        if explicit and not self.stages[explicit].implemented:
            raise NotImplementedStageError(f"stage '{explicit}' is not implemented yet")
        names = [explicit] if explicit else self._stage_range(from_stage, to_stage)
        targets: list[StepKey] = []
        named = {explicit, from_stage, to_stage}
        names = [n for n in names if n in named or not self.stages[n].on_demand]
        for name in names:
            if not self.stages[name].implemented:
                notes.append(f"skipping stage '{name}': not implemented yet")
                continue
            targets += self.steps_of(name, selected_seqs)
        # Every bad value of the selected stages at once; steps upstream of them are checked as they are reached.
        _refuse(CatalogError, "bad parameter value(s); nothing was run",
                [problem for key in targets for problem in self.parameter_problems(key)])
        chosen: dict[StepKey, list[str]] = {}
        allowed = set(names)

        def visit(key: StepKey, forced: bool) -> None:
            if key in chosen:
                return
            state = self.state(key)
            if state.status != "fresh" or forced:
                chosen[key] = ["forced (--force)"] if forced and state.status == "fresh" else state.reasons
            elif not only:
                return
            for ref, up in self.upstream(key):
                if only or (up[0] not in allowed and not stage and not self.stages[up[0]].on_demand):
                    continue
                visit(up, False)

        for key in targets:
            visit(key, force)
        if only:
            chosen = {k: v for k, v in chosen.items() if k[0] == only}
            for key in chosen:
                absent = [f"'{ref.name}' (stage {up[0]})" for ref, up in self.upstream(key) if self.read_manifest(up) is None]
                if absent:
                    raise MissingInputError(
                        f"--only {only}: {step_label(key)} needs {', '.join(absent)}, which has not been produced; "
                        f"build what it needs with: {run_command(*key)}"
                    )
        seq_order = {name: index for index, name in enumerate(self.catalog.sequences)}
        steps = sorted(chosen, key=lambda k: (self.order[k[0]], seq_order.get(k[1], -1)))
        _refuse(InputDataError, "missing or unusable input(s); nothing was run",
                [problem for key in steps for problem in self.input_problems(key)])
        return [PlannedStep(k, chosen[k]) for k in steps], notes

    def _stage_range(self, from_stage: str | None, to_stage: str | None) -> list[str]:
        names = list(self.stages)
        if from_stage:
            names = [n for n in names if n == from_stage or from_stage in self._stage_ancestors(n)]
        if to_stage:
            names = [n for n in names if n == to_stage or n in self._stage_ancestors(to_stage)]
        return names

    def _stage_ancestors(self, name: str) -> set[str]:
        """Stages ``name`` depends on (transitively), judged on every sequence it runs for."""
        found: set[str] = set()
        frontier = self.steps_of(name, self.catalog.sequences)
        seen: set[StepKey] = set()
        while frontier:
            key = frontier.pop()
            if key in seen:
                continue
            seen.add(key)
            for _, up in self.upstream(key):
                found.add(up[0])
                frontier.append(up)
        return found

    # -- execution ---------------------------------------------------------------------------
    def execute(self, key: StepKey, threads: int = 0) -> dict:
        """Run one step and commit its outputs atomically; returns the manifest.

        ``threads`` > 0 goes to the pipeline's ``set_threads`` hook before the step runs (a dask
        worker's share of the cores); 0 leaves the libraries' defaults.
        """
        stage = self.stages[key[0]]
        if not stage.implemented:
            raise NotImplementedStageError(f"stage '{stage.name}' is not implemented yet")
        parts = self.components(key, actual_inputs=True)
        fingerprint = stable_hash(parts)
        self.catalog.data_dir.mkdir(parents=True, exist_ok=True)
        token = f"{os.getpid()}-{secrets.token_hex(4)}"
        finals = {name: self.catalog.dataset(name, key[1]).filepath for name in stage.outputs}
        for final in finals.values():
            _remove_leftovers(final)
        temps = {name: final.parent / f".tmp-{token}.{final.name}" for name, final in finals.items()}
        ctx = self.context(key, temps, threads)
        self.catalog.hooks.give_threads(threads)
        keep_freed_memory()  # per process: a dask worker runs steps too
        memory = _PeakMemory()
        started = time.time()
        try:
            with memory:
                counts = stage.run(ctx) or {}
            missing = [name for name in stage.outputs if name not in stage.optional_outputs and not temps[name].exists()]
            if missing:
                raise RuntimeError(f"the stage finished without writing its output(s) {missing}")
        except BaseException as exc:
            for temp in temps.values():
                _remove(temp)
            if isinstance(exc, KeyboardInterrupt):
                raise
            frame = getattr(exc, "frame", None)
            if frame is None:
                frame = ctx.current_frame
            detail = "" if isinstance(exc, GGDError) else "".join(traceback.format_exception(exc)[-3:])
            raise StepFailed(key, frame, exc, detail) from exc
        manifest = {
            "stage": stage.name,
            "seq": key[1],
            "fingerprint": fingerprint,
            "components": parts,
            "outputs": {name: str(path) for name, path in finals.items() if temps[name].exists()},
            "counts": counts,
            "warnings": ctx.warnings,
            "wall_s": round(time.time() - started, 3),
            "peak_rss_mb": round(memory.peak_bytes / 2**20, 1),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(started)),
            "host": socket.gethostname(),
            "ggd_flow": __version__,
            "libraries": _library_versions(),
        }
        self._commit(key, finals, temps, manifest)
        self._expected.pop(key, None)
        return manifest

    def _commit(self, key: StepKey, finals: dict[str, Path], temps: dict[str, Path], manifest: dict) -> None:
        manifest_path = self.manifest_path(key)
        _remove(manifest_path)
        for name, final in finals.items():
            temp = temps[name]
            if temp.exists():
                trash = final.parent / f".old-{secrets.token_hex(4)}.{final.name}"
                if final.exists():
                    os.replace(final, trash)
                os.replace(temp, final)
                _remove(trash)
            else:
                _remove(final)  # an optional output this run did not produce must not linger
        manifest_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = manifest_path.parent / f".tmp-{secrets.token_hex(4)}.{manifest_path.name}"
        tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True, default=str))
        os.replace(tmp, manifest_path)


def _refuse(error: type[GGDError], heading: str, problems: list[str]) -> None:
    """Raise ``error``: ``heading``, then ``problems`` (each once, one a line); nothing when there are none."""
    if problems:
        lines = "\n  ".join(dict.fromkeys(problems))
        raise error(f"{heading}:\n  {lines}")


def _differences(old: dict, new: dict) -> list[str]:
    if not old:
        return ["the manifest predates fingerprint components"]
    reasons = []
    if old.get("version") != new.get("version"):
        reasons.append(f"code version {old.get('version')} -> {new.get('version')}")
    changed = _changed_keys(old.get("params", {}), new.get("params", {}))
    if changed:
        reasons.append("parameters changed: " + ", ".join(changed))
    if old.get("sequence") != new.get("sequence"):
        reasons.append("sequence entry changed")
    if old.get("extra") != new.get("extra"):
        reasons.append("generator or model changed")
    if old.get("sources") != new.get("sources"):
        reasons.append("source files changed")
    changed_inputs: dict[str, int] = {}  # dataset -> how many of its sequences changed
    for name in sorted(set(old.get("inputs", {})) | set(new.get("inputs", {}))):
        if old.get("inputs", {}).get(name) != new.get("inputs", {}).get(name):
            dataset = name.split("@")[0]
            changed_inputs[dataset] = changed_inputs.get(dataset, 0) + 1
    for dataset, count in changed_inputs.items():
        reasons.append(f"input '{dataset}' changed" + (f" ({count} sequences)" if count > 1 else ""))
    return reasons or ["fingerprint changed"]


def _changed_keys(old: Any, new: Any, prefix: str = "") -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new)):
            out += _changed_keys(old.get(key), new.get(key), f"{prefix}{key}.")
        return out
    return [prefix.rstrip(".")] if old != new else []


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink(missing_ok=True)


def _remove_leftovers(final: Path) -> None:
    """Delete temporaries and swapped-out copies an interrupted run left beside ``final``."""
    if not final.parent.exists():
        return
    for pattern in (f".tmp-*.{final.name}", f".old-*.{final.name}"):
        for leftover in final.parent.glob(pattern):
            _remove(leftover)


def _library_versions() -> dict[str, str]:
    versions = {}
    for name in LIBRARIES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return versions


class _PeakMemory:
    """Samples this process's resident memory while a step runs (ru_maxrss is process-lifetime)."""

    def __init__(self, interval_s: float = 0.02):
        self.interval_s = interval_s
        self.peak_bytes = 0
        self._stop = threading.Event()

    def _rss(self) -> int:
        try:
            with open("/proc/self/statm") as handle:
                return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
        except OSError:
            return 0

    def _sample(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.peak_bytes = max(self.peak_bytes, self._rss())

    def __enter__(self):
        self.peak_bytes = self._rss()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak_bytes = max(self.peak_bytes, self._rss())


def execute_remote(spec: CatalogSpec, key: StepKey, threads: int, *dependencies: Any) -> dict:
    """Entry point on a dask worker: rebuild the pipeline from the catalog spec and run one step.

    ``dependencies`` are the results of upstream steps; dask passes them only to order the work.
    """
    pipeline = Pipeline(spec.load())
    try:
        return pipeline.execute(key, threads)
    finally:
        pipeline.file_hashes.flush()
