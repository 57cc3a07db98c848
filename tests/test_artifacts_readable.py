"""Every array the stages write reads correctly with plain zarr and dask (no ggd-flow code): zarr v3
``dimension_names`` on every axis, attributes that say what a value means, and a first reduction that
gives the right number (float16 arrays say to reduce in float32: dask sums them in float16, which
overflows)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
import zarr

from ggd_flow.engine.catalog import load_catalog
from ggd_flow.engine.parallel import run_sequential
from ggd_flow.engine.runner import Pipeline

ROOT = Path(__file__).resolve().parents[1]
SEQ = "tiny_toy"
TOY = {"source": "toy", "seed": 3, "frames": 20, "size": [96, 128], "fps": 15, "speed": 1.5, "shake": 0.0, "movers": 1}


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    """ingest, features, flow, masks and track (on the motion masks) of one tiny toy sequence."""
    root = tmp_path_factory.mktemp("artifacts")
    extra = root / "tiny.yaml"
    extra.write_text(yaml.safe_dump({"sequences": {SEQ: TOY}}))
    pipeline = Pipeline(load_catalog([ROOT / "catalog.yaml", extra], [], root / "data"))
    plan, _ = pipeline.plan(stage="track")
    run_sequential(pipeline, plan)
    assert {key[0] for key in [step.key for step in plan]} == {"ingest", "features", "flow", "masks", "track"}
    return root / "data"


def arrays(data_dir: Path) -> list[tuple[Path, str | None]]:
    """(store, array name or None for a store that is one array) of every zarr array under ``data_dir``."""
    found = []
    for store in sorted(data_dir.rglob("*.zarr")):
        node = zarr.open(str(store), mode="r")
        found += [(store, None)] if isinstance(node, zarr.Array) else [(store, name) for name, _ in node.arrays()]
    return found


def test_every_stage_array_is_found(data_dir):
    names = {(store.relative_to(data_dir).as_posix(), name) for store, name in arrays(data_dir)}
    assert names >= {
        (f"02_frames/{SEQ}/frames.zarr", None), (f"02_frames/{SEQ}/gt_depth.zarr", None), (f"02_frames/{SEQ}/gt_masks.zarr", None),
        (f"03_features/{SEQ}.zarr", None), (f"03_flow/{SEQ}.zarr", "flow"), (f"03_flow/{SEQ}.zarr", "residual"),
        (f"03_flow/{SEQ}.zarr", "cue"), (f"03_flow/{SEQ}.zarr", "valid"), (f"04_masks/{SEQ}.zarr", "prob"),
        (f"04_masks/{SEQ}.zarr", "mask"), (f"05_tracking/{SEQ}/keyframe_depth.zarr", "inverse_depth"),
        (f"05_tracking/{SEQ}/keyframe_depth.zarr", "confidence"), (f"05_tracking/{SEQ}/keyframe_depth.zarr", "grid_pixels"),
    }


def test_every_array_names_its_axes_and_says_what_it_holds(data_dir):
    for store, name in arrays(data_dir):
        array = zarr.open_array(str(store), path=name or "", mode="r")
        where = f"{store}/{name or ''}"
        names = array.metadata.dimension_names
        assert names is not None and len(names) == array.ndim and all(names), where
        assert {"units", "meaning"} & set(array.attrs), f"{where} says neither its units nor what a value means"
        if array.dtype == np.float16:
            assert array.attrs.get("reduce_in") == "float32", where


def test_a_plain_dask_reduction_is_finite_and_right(data_dir):
    import dask.array as da

    for store, name in arrays(data_dir):
        lazy = da.from_zarr(str(store), component=name)
        reduce_in = zarr.open_array(str(store), path=name or "", mode="r").attrs.get("reduce_in")
        mean = float((lazy.astype(reduce_in) if reduce_in else lazy).mean().compute())
        exact = float(np.asarray(lazy, dtype=np.float64).mean())
        assert np.isfinite(mean) and mean == pytest.approx(exact, rel=1e-3, abs=1e-6), f"{store}/{name}: {mean} != {exact}"


def test_the_motion_probability_reduces_as_is(data_dir):
    import dask.array as da

    prob = da.from_zarr(str(data_dir / "04_masks" / f"{SEQ}.zarr"), component="prob")
    assert prob.dtype == np.float32 and 0.0 < float(prob.mean().compute()) < 1.0
    assert float(prob.max().compute()) <= 1.0 and float(prob.min().compute()) >= 0.0
