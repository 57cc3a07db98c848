"""What the engine takes from a pipeline module: the one door through which the domain comes in.

The engine is domain-free: it plans, fingerprints, runs and commits steps, and it knows only
generic artifact formats (:data:`ggd_flow.engine.datasets.DATASET_TYPES`). Everything about the
domain comes from the module the catalog names (``pipeline:``, default ``stages``):

``load_stages() -> {name: Stage}`` (required)
    The stages, in pipeline order.
``DATASET_TYPES: {type name: Dataset subclass}`` (optional)
    Domain dataset types usable as ``type:`` under ``datasets:``, next to the generic ones.
``check_sequence(name, entry, folder) -> dict`` (optional)
    Validates one ``sequences:`` entry (raise ``CatalogError``) and returns it with its file paths
    made absolute against ``folder``, the folder of the catalog file that declares it. Without
    it, entries are taken as they are.
``set_threads(count) -> None`` (optional)
    Called before every step: ``count`` > 0 threads when the engine gives the step a share of the
    cores (one dask worker among several on a machine), 0 for the libraries' own default. The
    pipeline hands them to its libraries (torch), so a step that changed its thread count for
    itself does not leave it to the next step of the same process.
``check_parameters(params, subtrees) -> [(dotted key, message)]`` (optional)
    The values under ``subtrees`` (a stage's declared parameters) of one sequence's resolved
    ``params`` that break their declaration, each with a one-line message naming the key, the
    value and what is allowed. The engine asks before any step of a plan runs. Without it every
    value is taken as it is.
"""

from __future__ import annotations

import functools
import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

from ggd_flow.engine.datasets import DATASET_TYPES, Dataset
from ggd_flow.errors import CatalogError


@dataclass(frozen=True)
class PipelineHooks:
    """A pipeline module's contributions, read once per module name."""

    module: str
    load_stages: Callable[[], dict]
    dataset_types: Mapping[str, type[Dataset]] = field(default_factory=lambda: dict(DATASET_TYPES))
    """The generic types plus the module's own."""
    check_sequence: Callable[[str, dict, Path], dict] | None = None
    set_threads: Callable[[int], None] | None = None
    check_parameters: Callable[[dict, tuple[str, ...]], list[tuple[str, str]]] | None = None

    def parameter_problems(self, params: dict, subtrees: tuple[str, ...]) -> list[tuple[str, str]]:
        """The pipeline's verdict on ``params`` (nothing to say when it has no check)."""
        return [] if self.check_parameters is None else list(self.check_parameters(params, subtrees))

    def sequence_entry(self, name: str, entry: dict, folder: Path) -> dict:
        """``entry`` checked by the pipeline (unchanged when it has no check)."""
        if self.check_sequence is None:
            return dict(entry)
        checked = self.check_sequence(name, dict(entry), folder)
        if not isinstance(checked, dict):
            raise TypeError(f"{self.module}.check_sequence must return the entry as a dict, got {type(checked).__name__}")
        return checked

    def give_threads(self, count: int) -> None:
        """Hand ``count`` threads to the pipeline's libraries (0: their default; nothing without a hook)."""
        if self.set_threads is not None:
            self.set_threads(max(0, count))


@functools.cache
def pipeline_hooks(module_name: str) -> PipelineHooks:
    """Import the pipeline module ``module_name`` and collect its hooks (see the module docstring)."""
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name is not None and module_name.startswith(exc.name):
            raise CatalogError(f"pipeline module '{module_name}' (catalog key 'pipeline:') cannot be imported: {exc}") from None
        raise
    if not callable(getattr(module, "load_stages", None)):
        raise CatalogError(f"pipeline module '{module_name}' has no load_stages() function")
    extra = dict(getattr(module, "DATASET_TYPES", {}))
    clash = sorted(set(extra) & set(DATASET_TYPES))
    if clash:
        raise CatalogError(f"pipeline module '{module_name}' redefines the engine's dataset type(s) {clash}; give them other names")
    return PipelineHooks(
        module=module_name,
        load_stages=module.load_stages,
        dataset_types={**DATASET_TYPES, **extra},
        check_sequence=getattr(module, "check_sequence", None),
        set_threads=getattr(module, "set_threads", None),
        check_parameters=getattr(module, "check_parameters", None),
    )
