"""What a pipeline stage is, and what it is given when it runs.

A stage module in ``stages/`` defines one module-level ``STAGE = Stage(...)`` and a ``run(ctx)``
function. ``run`` reads inputs through ``ctx.load``/``ctx.input_path``, writes every output under
``ctx.output_path(name)`` (a temporary path the engine renames into place when ``run`` returns)
or with ``ctx.save(name, data)``, and returns a dict of counts for the manifest. It must not
import heavy libraries at module level: the CLI imports every stage module for ``status``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, Iterator

from ggd_flow.errors import MissingInputError

if TYPE_CHECKING:
    from ggd_flow.engine.catalog import Catalog


def manifest_file(data_dir: Path, stage_name: str, seq: str | None) -> Path:
    """Where the manifest of step (stage, seq) lives: ``manifests/{stage}/{seq}.json`` (``_global`` for global stages)."""
    return Path(data_dir) / "manifests" / stage_name / f"{seq if seq is not None else '_global'}.json"


def run_command(stage_name: str, seq: str | None) -> str:
    """``ggd-flow run --stage S [--seq Q]``: the command that (re)builds a step and whatever it needs. The CLI
    adds the user's catalogs, data directory and parameters to every such command in a message."""
    return f"ggd-flow run --stage {stage_name}" + (f" --seq {seq}" if seq is not None else "")


@dataclass(frozen=True)
class InputRef:
    """One artifact a step reads: dataset ``name`` of sequence ``seq`` (None for global datasets)."""

    name: str
    seq: str | None
    optional: bool = False
    """Optional inputs may legitimately be absent after their producer ran (e.g. ``gt_poses``)."""


@dataclass(frozen=True)
class Stage:
    """A pipeline stage: its contract with the engine."""

    name: str
    """Stage name used on the command line (``--stage NAME``) and in manifests."""
    version: str
    """Code version; bump it whenever the stage's outputs change for the same inputs."""
    outputs: tuple[str, ...]
    """Catalog dataset names this stage writes."""
    run: Callable[["StepContext"], dict | None]
    """The function that does the work (see module docstring)."""
    inputs: tuple[str, ...] = ()
    """Dataset names of the same sequence it reads (for global stages: none)."""
    optional_inputs: tuple[str, ...] = ()
    """Dataset names it reads when they exist (their producer must still have run)."""
    extra_inputs: Callable[["StepContext"], list[InputRef]] | None = None
    """Inputs that depend on parameters or on other sequences, e.g. a trained model."""
    params: tuple[str, ...] = ()
    """Dotted parameter keys (or subtrees) the stage reads; only these reach ``ctx.params`` and
    the fingerprint, so changing any other parameter does not re-run it."""
    optional_outputs: tuple[str, ...] = ()
    """Outputs the stage may legitimately not write (``gt_poses`` for a source without poses)."""
    per_sequence: bool = True
    """False for stages that run once for the whole catalog (``gmm_train``)."""
    source_files: Callable[["StepContext"], list[Path]] | None = None
    """Raw files whose content goes into the fingerprint (readers of raw sources)."""
    fingerprint_extra: Callable[["StepContext"], Any] | None = None
    """Extra JSON-able values for the fingerprint (e.g. the version of a data generator)."""
    check_inputs: Callable[["StepContext"], list[str]] | None = None
    """Problems with what the step will read that can be seen before it runs (a source folder that does not
    exist), one message each; the engine asks every step of a plan before the first runs and stops on any."""
    reads_sequence_config: bool = False
    """True puts the sequence's catalog entry (source, path, camera, ...) into the fingerprint."""
    applies_to: Callable[[dict], bool] | None = None
    """Predicate on a sequence's config; False skips the stage for that sequence."""
    on_demand: bool = False
    """True: a plain ``run`` leaves it out; it runs when named, or when a step that runs needs it
    (``gmm_train``: training happens when asked for, or when masks are set to a trained model)."""
    implemented: bool = True
    """False for contract placeholders: a plain ``run`` skips them, asking for one is an error."""
    description: str = ""


@dataclass
class StepContext:
    """Everything one (stage, sequence) step may use. Built by the engine."""

    stage: Stage
    seq: str | None
    catalog: "Catalog"
    params: dict
    """Resolved parameters, restricted to the subtrees the stage declares (nested dicts)."""
    sequence: dict = field(default_factory=dict)
    """This sequence's catalog entry (source, path, camera, ...), as the pipeline's check returned it (paths absolute)."""
    threads: int = 0
    """Threads the engine gives this step (0: the libraries' defaults). The pipeline's
    ``set_threads`` hook has already applied them before ``run`` (see ggd_flow.engine.hooks)."""
    temp_outputs: dict[str, Path] = field(default_factory=dict)
    current_frame: int | None = None
    warnings: list[str] = field(default_factory=list)
    """What :meth:`warn` was told; kept in the manifest and printed after the step."""
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("ggd_flow"))

    @property
    def sequence_file(self) -> Path | None:
        """The catalog file that declares this step's sequence (None for global steps)."""
        return self.catalog.sequence_files.get(self.seq) if self.seq is not None else None

    def warn(self, message: str) -> None:
        """Something the user should know about an otherwise good result (frames skipped, a guessed camera):
        printed on the terminal when the step is done and kept in its manifest."""
        self.warnings.append(message)

    @property
    def torch_threads(self) -> int:
        """The name stages used for :attr:`threads` before the thread hook; the same value."""
        return self.threads

    # -- reading -----------------------------------------------------------------------------
    def input_path(self, name: str, seq: str | None = "__same__") -> Path:
        """Final on-disk path of an input artifact (raises MissingInputError when absent)."""
        ds = self.catalog.dataset(name, self.seq if seq == "__same__" else seq)
        if not ds.exists():
            raise MissingInputError(
                f"stage '{self.stage.name}' needs dataset '{name}' for sequence '{self.seq}' at {ds.filepath}, "
                f"which does not exist; build it and this step with: {run_command(self.stage.name, self.seq)}"
            )
        return ds.filepath

    def has_input(self, name: str, seq: str | None = "__same__") -> bool:
        return self.catalog.dataset(name, self.seq if seq == "__same__" else seq).exists()

    def load(self, name: str, seq: str | None = "__same__") -> Any:
        """Load an input artifact (zarr: lazy read-only Array/Group; parquet: DataFrame; ...)."""
        self.input_path(name, seq)
        return self.catalog.dataset(name, self.seq if seq == "__same__" else seq).load()

    def manifest(self, stage_name: str, seq: str | None = "__same__") -> dict | None:
        """Another step's manifest (``wall_s``, ``peak_rss_mb``, ``counts``, ...); None if it has not run."""
        import json

        seq = self.seq if seq == "__same__" else seq
        path = manifest_file(self.catalog.data_dir, stage_name, seq)
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            return None

    def param(self, dotted: str, default: Any = ...) -> Any:
        """``ctx.param("masks.dilation_radius")``; a missing key without default is a CatalogError."""
        from ggd_flow.engine.catalog import lookup

        return lookup(self.params, dotted, default, where=f"parameters of stage '{self.stage.name}'")

    # -- writing -----------------------------------------------------------------------------
    def output_path(self, name: str) -> Path:
        """Temporary path to write output ``name`` to; renamed into place when ``run`` returns."""
        if name not in self.temp_outputs:
            raise KeyError(f"stage '{self.stage.name}' does not declare output '{name}' (declared: {list(self.temp_outputs)})")
        path = self.temp_outputs[name]
        path.parent.mkdir(parents=True, exist_ok=True)
        return path

    def output_dataset(self, name: str):
        """The output as a Dataset object bound to its temporary path (for ``save``)."""
        ds = self.catalog.dataset(name, self.seq)
        return type(ds)(self.output_path(name), ds.options)

    def save(self, name: str, data: Any, **kwargs) -> None:
        self.output_dataset(name).save(data, **kwargs)

    # -- progress ----------------------------------------------------------------------------
    def progress(self, items: Iterable, total: int | None = None, desc: str = "frames") -> Iterator:
        """Iterate with a progress display; the index reached is reported if the step fails."""
        from ggd_flow.engine.progress import Progress

        label = f"{self.stage.name}[{self.seq}] {desc}" if self.seq else f"{self.stage.name} {desc}"
        for index, item in enumerate(Progress(items, total=total, desc=label)):
            self.current_frame = index
            yield item
        self.current_frame = None


def placeholder_stage(name: str, **contract: Any) -> Stage:
    """A stage that is part of the pipeline contract but not implemented yet.

    A plain ``ggd-flow run`` skips it with a note; asking for it by name raises a clear error.
    It never writes fake outputs.
    """
    from ggd_flow.errors import NotImplementedStageError

    def run(ctx: StepContext) -> dict:
        raise NotImplementedStageError(f"stage '{name}' is not implemented yet")

    return Stage(name=name, version="0", run=run, implemented=False, **contract)
