"""The real ingest, track and evaluate stages through the engine on a tiny generated toy sequence.

``tracking.masks: gt`` takes the static weights from the toy's ground-truth masks, so the features,
flow and masks stages need not run.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
import zarr

from ggd_flow.engine.catalog import load_catalog
from ggd_flow.engine.parallel import run_sequential
from ggd_flow.engine.runner import Pipeline, StepFailed
from ggd_flow.errors import CatalogError, GGDError
from ggd_flow.geometry import pose_from_tum
from ggd_flow.io.toy_writer import write_toy_sequence
from ggd_flow.metrics.lpips_weights import lpips_files
from ggd_flow.toy import ToyConfig
from stages import evaluate

DEFAULT_LPIPS_NOTE = lpips_files("alex", None, None).missing_reason()  # the catalog's default LPIPS on this machine

ROOT = Path(__file__).resolve().parents[1]
SEQ = "tiny_toy"
FRAMES, HW = 20, (96, 128)
TOY = {"source": "toy", "seed": 1, "frames": FRAMES, "size": list(HW), "fps": 15, "speed": 1.5, "shake": 0.0, "movers": 1}
# The map stage runs before evaluate: here with few steps and no uncertainty MLP (no features stage).
GT_MASKS = ["tracking.masks=gt", "mapping.uncertainty=false", "mapping.iterations_per_keyframe=2", "mapping.final_iterations=2"]
KEYFRAME_COLUMNS = ["keyframe", "index", "timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw", "mean_residual_px"]
LOG_COLUMNS = ["phase", "keyframes", "window", "iteration", "cost", "accepted", "active_edges", "seconds"]


def make_pipeline(data_dir: Path, sequences: dict, overrides: list[str]) -> Pipeline:
    extra = data_dir.parent / f"{data_dir.name}.catalog.yaml"
    extra.write_text(yaml.safe_dump({"sequences": sequences}))
    return Pipeline(load_catalog([ROOT / "catalog.yaml", extra], list(overrides), data_dir))


def plan_keys(pipeline: Pipeline, **selection) -> list:
    return [step.key for step in pipeline.plan(**selection)[0]]


def run(pipeline: Pipeline, **selection) -> list:
    plan, _ = pipeline.plan(**selection)
    run_sequential(pipeline, plan)
    return [step.key for step in plan]


@pytest.fixture(scope="module")
def tracked(tmp_path_factory) -> Pipeline:
    data_dir = tmp_path_factory.mktemp("track_stage") / "data"
    pipeline = make_pipeline(data_dir, {SEQ: TOY}, GT_MASKS)
    steps = run(pipeline, stage="evaluate", seqs=[SEQ])
    assert steps == [("ingest", SEQ), ("track", SEQ), ("map", SEQ), ("evaluate", SEQ)]  # no features / flow / masks
    return pipeline


def load(pipeline: Pipeline, name: str):
    return pipeline.catalog.dataset(name, SEQ).load()


def test_trajectory_has_one_pose_per_frame_at_the_frame_timestamps(tracked):
    index = load(tracked, "frames_index")
    timestamps, poses = load(tracked, "trajectory")
    assert len(index) == FRAMES and poses.shape == (FRAMES, 4, 4)
    np.testing.assert_allclose(timestamps, index["timestamp"].to_numpy(), atol=1e-6)
    assert np.isfinite(poses).all()
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-6)
    assert np.abs(poses[1:, :3, 3]).max() > 1e-3  # the camera moved


def test_keyframes_table(tracked):
    keyframes = load(tracked, "keyframes")
    assert list(keyframes.columns) == KEYFRAME_COLUMNS
    assert keyframes["keyframe"].tolist() == list(range(len(keyframes))) and len(keyframes) >= 2
    frames = keyframes["index"].to_numpy()
    assert frames[0] == 0 and np.all(np.diff(frames) > 0) and frames[-1] < FRAMES
    index = load(tracked, "frames_index")
    np.testing.assert_allclose(keyframes["timestamp"], index["timestamp"].to_numpy()[frames])
    # The keyframe poses are the trajectory's poses at those frames.
    _, poses = load(tracked, "trajectory")
    keyframe_poses = pose_from_tum(keyframes[["tx", "ty", "tz", "qx", "qy", "qz", "qw"]].to_numpy())
    np.testing.assert_allclose(keyframe_poses, poses[frames], atol=1e-5)
    residual = keyframes["mean_residual_px"].to_numpy()
    assert np.isfinite(residual).all() and np.all(residual >= 0) and np.all(residual < 2.0)


def test_keyframe_depth_arrays_and_attrs(tracked):
    group = zarr.open_group(str(tracked.catalog.dataset("keyframe_depth", SEQ).filepath), mode="r")
    keyframes = load(tracked, "keyframes")
    count, grid_hw = len(keyframes), (HW[0] // 8, HW[1] // 8)
    inverse_depth, confidence, grid = group["inverse_depth"], group["confidence"], group["grid_pixels"]
    assert inverse_depth.shape == (count, *grid_hw) and inverse_depth.dtype == np.float32
    assert confidence.shape == (count, *grid_hw) and confidence.dtype == np.float32
    assert grid.shape == (*grid_hw, 2) and grid.dtype == np.float32
    assert inverse_depth.chunks[0] == 1  # one keyframe per chunk, like every frame artifact
    values = inverse_depth[:]
    assert np.isfinite(values).all() and np.all(values > 0)
    assert np.all(confidence[:] >= 0) and confidence[:].max() > 0
    np.testing.assert_array_equal(grid[0, 0], [3.5, 3.5])
    attrs = dict(group.attrs)
    frames = zarr.open(str(tracked.catalog.dataset("frames", SEQ).filepath), mode="r")
    assert attrs["grid_stride"] == 8 and attrs["frame_size"] == list(HW)
    np.testing.assert_allclose(attrs["intrinsics"], frames.attrs["intrinsics"])
    assert attrs["keyframe_frames"] == keyframes["index"].tolist()
    assert attrs["scale"].startswith("normalised")
    assert "units" in dict(inverse_depth.attrs) and "meaning" in dict(confidence.attrs)


def test_optimisation_log_and_manifest(tracked):
    log = load(tracked, "tracking_log")
    assert list(log.columns) == LOG_COLUMNS and len(log) > 0
    assert set(log["phase"]) <= {"warmup", "frontend", "backend"} and "backend" in set(log["phase"])
    assert np.isfinite(log["cost"]).all() and (log["seconds"] >= 0).all() and log["accepted"].dtype == bool
    manifest = json.loads((tracked.catalog.data_dir / "manifests" / "track" / f"{SEQ}.json").read_text())
    counts = manifest["counts"]
    assert counts["frames"] == FRAMES and counts["keyframes"] == len(load(tracked, "keyframes"))
    assert counts["iterations"] == len(log) and counts["warnings"] == 0
    assert manifest["components"]["params"]["tracking"]["masks"] == "gt"


def test_evaluate_reports_a_finite_small_ate(tracked):
    table = load(tracked, "metrics")
    assert len(table) == 1
    row = table.iloc[0]
    assert row["seq"] == SEQ and row["note"] == evaluate.join_notes(DEFAULT_LPIPS_NOTE) and row["pairs"] == FRAMES and row["frames"] == FRAMES
    assert math.isfinite(row["ate_rmse_cm"]) and math.isfinite(row["scale"])
    assert row["ate_rmse_percent_of_path"] < 10.0
    assert math.isfinite(row["track_wall_s"]) and row["track_wall_s"] > 0


def test_second_run_is_a_noop_and_tracking_params_rerun_only_track(tracked):
    data_dir = tracked.catalog.data_dir
    assert plan_keys(make_pipeline(data_dir, {SEQ: TOY}, GT_MASKS), stage="evaluate", seqs=[SEQ]) == []
    changed = make_pipeline(data_dir, {SEQ: TOY}, GT_MASKS + ["tracking.huber=2.0"])
    plan, _ = changed.plan(stage="evaluate", seqs=[SEQ])
    assert [step.key for step in plan] == [("track", SEQ), ("map", SEQ), ("evaluate", SEQ)]
    assert "parameters changed: tracking.huber" in plan[0].reasons


def test_gmm_masks_make_the_masks_stage_an_input(tracked):
    """The default (tracking.masks: gmm) needs the masks stage; gt and none do not."""
    data_dir = tracked.catalog.data_dir
    gmm = plan_keys(make_pipeline(data_dir, {SEQ: TOY}, []), stage="track", seqs=[SEQ])
    assert ("masks", SEQ) in gmm and gmm[-1] == ("track", SEQ)
    none = plan_keys(make_pipeline(data_dir, {SEQ: TOY}, ["tracking.masks=none"]), stage="track", seqs=[SEQ])
    assert none == [("track", SEQ)]


def test_depth_prior_gives_metric_scale(tracked, tmp_path):
    data_dir = tmp_path / "data"
    shutil.copytree(tracked.catalog.data_dir, data_dir)
    pipeline = make_pipeline(data_dir, {SEQ: TOY}, GT_MASKS + ["tracking.depth_prior=gt"])
    assert run(pipeline, stage="evaluate", seqs=[SEQ]) == [("track", SEQ), ("map", SEQ), ("evaluate", SEQ)]
    attrs = dict(zarr.open_group(str(pipeline.catalog.dataset("keyframe_depth", SEQ).filepath), mode="r").attrs)
    assert attrs["scale"].startswith("metric")
    row = pipeline.catalog.dataset("metrics", SEQ).load().iloc[0]
    assert row["scale"] == pytest.approx(1.0, abs=0.15)


def test_gt_masks_on_a_sequence_without_them_is_a_catalog_error(tmp_path):
    raw = tmp_path / "raw"
    write_toy_sequence(raw, ToyConfig(seed=1, frames=4, size=(48, 64), movers=1))
    shutil.rmtree(raw / "masks")  # a TUM folder without masks/
    pipeline = make_pipeline(tmp_path / "data", {"no_masks": {"source": "tum", "path": str(raw)}}, GT_MASKS)
    with pytest.raises(StepFailed, match="sequence 'no_masks' has no ground-truth masks") as error:
        run(pipeline, stage="track", seqs=["no_masks"])
    assert isinstance(error.value, GGDError)  # the CLI prints it and exits with status 2
    assert isinstance(error.value.cause, CatalogError)
    assert error.value.key == ("track", "no_masks")
    assert not pipeline.catalog.dataset("trajectory", "no_masks").exists()


def test_changed_external_depth_reruns_track(tracked, tmp_path):
    data_dir = tmp_path / "data"
    shutil.copytree(tracked.catalog.data_dir, data_dir)
    depth = zarr.open(str(tracked.catalog.dataset("gt_depth", SEQ).filepath), mode="r")[:]
    external = tmp_path / f"{SEQ}_depth.zarr"
    zarr.create_array(str(external), data=depth, chunks=(1, *HW), zarr_format=3)
    overrides = GT_MASKS + ["tracking.depth_prior=external", f"tracking.depth_prior_path={tmp_path}/{{seq}}_depth.zarr"]
    assert run(make_pipeline(data_dir, {SEQ: TOY}, overrides), stage="track", seqs=[SEQ]) == [("track", SEQ)]
    zarr.create_array(str(external), data=2.0 * depth, chunks=(1, *HW), zarr_format=3, overwrite=True)  # twice as far
    assert plan_keys(make_pipeline(data_dir, {SEQ: TOY}, overrides), stage="track", seqs=[SEQ]) == [("track", SEQ)]
