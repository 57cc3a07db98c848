"""Tiny fake stages for engine tests: no torch, fast, observable side effects.

``make`` writes ``[frames, 4]`` int64 numbers (value + frame index), ``double`` doubles them,
``total`` sums every sequence's doubled numbers into a JSON file. ``make`` sleeps
``make.sleep_s`` per frame so tests can kill it mid-write, and fails at frame ``make.fail_at``.
Every run appends a line to ``<data_dir>/runs.log`` so tests can count executions.

As a pipeline module it also gives the engine its hooks (see ggd_flow.engine.hooks): a sequence
check (``frames`` must be a positive whole number), a ``numbers_text`` dataset type, a thread
hook that records what it was given in :data:`THREADS_GIVEN` and declared parameters
(:data:`PARAMETERS`). It has no source kinds: the engine does not know any.
"""

from __future__ import annotations

import time

import numpy as np

from ggd_flow.config import ParameterSchema, number, whole_number
from ggd_flow.engine.datasets import Dataset, create_zarr_array
from ggd_flow.engine.stage import InputRef, Stage, placeholder_stage
from ggd_flow.errors import CatalogError, InputDataError

THREADS_GIVEN: list[int] = []


def _record(ctx) -> None:
    with open(ctx.catalog.data_dir / "runs.log", "a") as handle:
        handle.write(f"{ctx.stage.name} {ctx.seq}\n")


def run_make(ctx):
    _record(ctx)
    frames = int(ctx.sequence.get("frames", 5))
    out = create_zarr_array(ctx.output_path("numbers"), None, (frames, 4), "int64", {"value": ctx.param("make.value")})
    for index in ctx.progress(range(frames), total=frames):
        if index == ctx.param("make.fail_at"):
            raise InputDataError("synthetic bad frame", frame=index)
        out[index] = ctx.param("make.value") + index
        time.sleep(ctx.param("make.sleep_s"))
    return {"frames": frames}


def run_double(ctx):
    _record(ctx)
    numbers = ctx.load("numbers")[:]
    ctx.save("doubled", numbers * ctx.param("double.factor"))
    return {"frames": len(numbers)}


def run_total(ctx):
    _record(ctx)
    total = sum(int(ctx.load("doubled", seq)[:].sum()) for seq in ctx.catalog.sequences)
    ctx.save("total", {"total": total})
    return {}


def run_audit(ctx):
    _record(ctx)
    ctx.save("audit", {"frames": int(ctx.load("numbers").shape[0])})
    return {}


def total_inputs(ctx):
    return [InputRef("doubled", seq) for seq in ctx.catalog.sequences]


class NumbersTextDataset(Dataset):
    """A pipeline's own dataset type: whole numbers, one a line."""

    type_name = "numbers_text"

    def load(self):
        return [int(line) for line in self.filepath.read_text().split()]

    def save(self, data) -> None:
        self.filepath.parent.mkdir(parents=True, exist_ok=True)
        self.filepath.write_text("".join(f"{int(v)}\n" for v in data))


DATASET_TYPES = {NumbersTextDataset.type_name: NumbersTextDataset}


def check_sequence(name, entry, folder):
    frames = entry.get("frames", 5)
    if isinstance(frames, bool) or not isinstance(frames, int) or frames <= 0:
        raise CatalogError(f"sequence '{name}': 'frames' must be a positive whole number, got {frames!r}")
    return entry


def set_threads(count):
    THREADS_GIVEN.append(count)


PARAMETERS = ParameterSchema({"make.value": whole_number(0), "make.sleep_s": number(0), "make.fail_at": whole_number(-1),
                              "double.factor": number()})
check_parameters = PARAMETERS.problems


def load_stages():
    return {
        "make": Stage(name="make", version="1", outputs=("numbers",), params=("make",), reads_sequence_config=True, run=run_make),
        "double": Stage(name="double", version="1", inputs=("numbers",), outputs=("doubled",), params=("double",), run=run_double),
        "total": Stage(name="total", version="1", per_sequence=False, extra_inputs=total_inputs, outputs=("total",), run=run_total),
        "audit": Stage(name="audit", version="1", inputs=("numbers",), outputs=("audit",), on_demand=True, run=run_audit),
        "later": placeholder_stage("later", inputs=("doubled",), outputs=("later_out",)),
    }


CATALOG = """
pipeline: fake_stages
sequences:
  alpha: {frames: 5}
  beta: {frames: 3}
datasets:
  numbers: {type: zarr, filepath: "numbers/{seq}.zarr"}
  doubled: {type: zarr, filepath: "doubled/{seq}.zarr"}
  total: {type: json, filepath: "total.json"}
  later_out: {type: json, filepath: "later/{seq}.json"}
  audit: {type: json, filepath: "audit/{seq}.json"}
params:
  make: {value: 10, sleep_s: 0.0, fail_at: -1}
  double: {factor: 2}
"""
