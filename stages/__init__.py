"""The pipeline's stages, in pipeline order. Each module defines ``STAGE`` (see ggd_flow.engine.stage).

This package is the pipeline module the catalog names (``pipeline: stages``, the default). Besides
``load_stages`` it hands the engine its domain hooks (see ggd_flow.engine.hooks), defined in
``ggd_flow.pipeline``: the domain dataset types, the check of a sequence entry and the thread setting; and the
declared type and range of every parameter, from ``ggd_flow.param_schema``.

Stage modules import only light modules at import time, so listing them is fast.
"""

from __future__ import annotations

import importlib

from ggd_flow.param_schema import check_parameters
from ggd_flow.pipeline import DATASET_TYPES, check_sequence, set_threads

__all__ = ["DATASET_TYPES", "STAGE_MODULES", "check_parameters", "check_sequence", "load_stages", "set_threads"]

STAGE_MODULES = ("ingest", "features", "depth", "flow", "gmm_train", "masks", "mask_eval", "track", "map", "evaluate", "report")


def load_stages() -> dict:
    """``{name: Stage}`` in pipeline order."""
    stages = {}
    for module_name in STAGE_MODULES:
        stage = importlib.import_module(f"stages.{module_name}").STAGE
        stages[stage.name] = stage
    return stages
