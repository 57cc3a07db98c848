"""The evaluate stage in the engine, with fake ingest and track stages writing its inputs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ggd_flow.io.poses import POSE_COLUMNS

from ggd_flow.engine.catalog import load_catalog
from ggd_flow.engine.parallel import run_sequential
from ggd_flow.engine.runner import Pipeline, StepFailed
from ggd_flow.engine.stage import Stage
from ggd_flow.errors import CatalogError
from ggd_flow.geometry import pose_to_tum, quat_to_rotation
from ggd_flow.metrics.rendering import static_psnr_ssim
from ggd_flow.metrics.lpips_weights import lpips_files
from ggd_flow.metrics.trajectory import evaluate_trajectory, path_length
from stages import evaluate

DEFAULT_LPIPS_NOTE = lpips_files("alex", None, None).missing_reason()  # the catalog's default LPIPS on this machine

ROOT = Path(__file__).resolve().parents[1]
FRAMES, KEYFRAME_EVERY = 60, 5
WITH_GT = "toy_walker"  # toy_crowd gets no ground truth
SCALE = 0.4  # the fake tracker's arbitrary monocular scale
SIZE = (12, 16)


def fake_frames() -> np.ndarray:  # [N, H, W, 3] uint8
    return np.random.default_rng(1).integers(0, 256, (FRAMES, *SIZE, 3), dtype=np.uint8)


def fake_dynamic() -> np.ndarray:  # [N, H, W] bool: a mover in the top-left corner
    dynamic = np.zeros((FRAMES, *SIZE), bool)
    dynamic[:, :4, :5] = True
    return dynamic


def ground_truth() -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(FRAMES) / 30.0
    poses = np.tile(np.eye(4), (FRAMES, 1, 1))
    poses[:, :3, 3] = np.column_stack([np.sin(t), 0.2 * np.cos(3 * t), 0.4 * t])
    poses[:, :3, :3] = quat_to_rotation(np.column_stack([0.1 * t, np.zeros(FRAMES), 0.05 * t, np.ones(FRAMES)]))
    return np.round(1000.0 + t, 6), poses


def run_ingest(ctx):
    timestamps, poses = ground_truth()
    ctx.save("frames_index", pd.DataFrame({"index": np.arange(FRAMES), "timestamp": timestamps, "source_file": ["f.png"] * FRAMES}))
    ctx.save("frames", fake_frames())
    if ctx.seq == WITH_GT:
        ctx.save("gt_masks", fake_dynamic())
        table = {"index": np.arange(FRAMES), "timestamp": timestamps}
        table.update(dict(zip(POSE_COLUMNS, pose_to_tum(poses).T)))
        ctx.save("gt_poses", pd.DataFrame(table))
    return {"frames": FRAMES}


def run_track(ctx):
    timestamps, poses = ground_truth()
    keep = np.arange(0, FRAMES, KEYFRAME_EVERY)
    rotation = quat_to_rotation(np.array([0.2, -0.1, 0.4, 0.9]))
    estimate = poses[keep].copy()
    noise = np.random.default_rng(0).normal(scale=0.01, size=(len(keep), 3))
    estimate[:, :3, 3] = SCALE * (poses[keep, :3, 3] + noise) @ rotation.T + np.array([1.0, 2.0, 3.0])
    ctx.save("trajectory", (timestamps[keep], estimate))
    ctx.save("keyframes", pd.DataFrame({"index": keep, "timestamp": timestamps[keep]}))
    return {"keyframes": len(keep)}


def run_masks(ctx):
    ctx.save("masks", {"mask": fake_dynamic()})


def fake_renders() -> np.ndarray:
    """The frames, off by 4 grey levels on static pixels and wrong (black) under the mover."""
    renders = np.clip(fake_frames().astype(int) + 4, 0, 255).astype(np.uint8)
    renders[fake_dynamic()] = 0
    return renders


def run_map(ctx):
    ctx.save("renders", {"rgb": fake_renders(), "depth": np.ones((FRAMES, *SIZE), np.float32)})


STAGES = {
    "ingest": Stage(name="ingest", version="1", outputs=("frames_index", "frames", "gt_poses", "gt_masks"),
                    optional_outputs=("gt_poses", "gt_masks"), run=run_ingest),
    "masks": Stage(name="masks", version="1", inputs=("frames",), outputs=("masks",), run=run_masks),
    "track": Stage(name="track", version="1", inputs=("frames_index",), outputs=("trajectory", "keyframes"), run=run_track),
    "map": Stage(name="map", version="1", inputs=("frames", "trajectory"), outputs=("renders",), run=run_map),
    "evaluate": evaluate.STAGE,
}


def make_pipeline(data_dir: Path, overrides: list[str] = ()) -> Pipeline:
    return Pipeline(load_catalog([ROOT / "catalog.yaml"], list(overrides), data_dir), stages=STAGES)


def run(pipeline: Pipeline, **selection) -> list:
    plan, _ = pipeline.plan(**selection)
    run_sequential(pipeline, plan)
    return [step.key for step in plan]


def metrics(pipeline: Pipeline, seq: str) -> dict:
    table = pipeline.catalog.dataset("metrics", seq).load()
    assert list(table.columns) == list(evaluate.COLUMNS) and len(table) == 1
    return table.iloc[0].to_dict()


def track_manifest(data_dir: Path, seq: str) -> dict:
    return json.loads((data_dir / "manifests" / "track" / f"{seq}.json").read_text())


def test_row_with_ground_truth(tmp_path):
    pipeline = make_pipeline(tmp_path)
    assert run(pipeline, stage="evaluate", seqs=[WITH_GT]) == [
        ("ingest", WITH_GT), ("masks", WITH_GT), ("track", WITH_GT), ("map", WITH_GT), ("evaluate", WITH_GT)
    ]
    row = metrics(pipeline, WITH_GT)
    gt_times, gt_poses = ground_truth()
    expected = evaluate_trajectory((gt_times, gt_poses), pipeline.catalog.dataset("trajectory", WITH_GT).load(), "sim3")
    assert row["seq"] == WITH_GT and row["align"] == "sim3" and row["note"] == evaluate.join_notes(DEFAULT_LPIPS_NOTE)
    assert row["pairs"] == FRAMES // KEYFRAME_EVERY and row["frames"] == FRAMES and row["keyframes"] == FRAMES // KEYFRAME_EVERY
    for stat in ("rmse", "std", "mean", "median", "max"):
        assert row[f"ate_{stat}_cm"] == pytest.approx(100.0 * expected[stat], rel=1e-9)
    assert 0.1 < row["ate_rmse_cm"] < 3.0  # the 1 cm noise, aligned away only in part
    assert row["scale"] == pytest.approx(1.0 / SCALE, rel=0.05)
    assert row["path_length_m"] == pytest.approx(path_length(gt_poses))
    assert row["ate_rmse_percent_of_path"] == pytest.approx(row["ate_rmse_cm"] / row["path_length_m"])
    manifest = track_manifest(tmp_path, WITH_GT)
    assert row["track_wall_s"] == manifest["wall_s"] and row["track_peak_rss_mb"] == manifest["peak_rss_mb"]
    assert json.loads((tmp_path / "manifests" / "evaluate" / f"{WITH_GT}.json").read_text())["counts"]["pairs"] == row["pairs"]


def test_row_without_ground_truth(tmp_path):
    pipeline = make_pipeline(tmp_path)
    run(pipeline, stage="evaluate", seqs=["toy_crowd"])
    row = metrics(pipeline, "toy_crowd")
    assert row["note"] == evaluate.join_notes("no ground truth", DEFAULT_LPIPS_NOTE) and row["pairs"] == 0
    for column in ("ate_rmse_cm", "ate_std_cm", "ate_mean_cm", "ate_median_cm", "ate_max_cm", "scale", "path_length_m", "ate_rmse_percent_of_path"):
        assert math.isnan(row[column]), column
    assert row["frames"] == FRAMES and row["keyframes"] == FRAMES // KEYFRAME_EVERY
    assert row["track_wall_s"] == track_manifest(tmp_path, "toy_crowd")["wall_s"]


@pytest.mark.parametrize("seq, source", [(WITH_GT, "gt"), ("toy_crowd", "gmm")])
def test_rendering_columns_on_static_pixels(tmp_path, seq, source):
    pipeline = make_pipeline(tmp_path)
    run(pipeline, stage="evaluate", seqs=[seq])
    row = metrics(pipeline, seq)
    per_frame = pipeline.catalog.dataset("render_metrics", seq).load()
    assert list(per_frame.columns) == list(evaluate.RENDER_COLUMNS) and len(per_frame) == FRAMES
    frames, renders, static = fake_frames(), fake_renders(), ~fake_dynamic()
    expected = [static_psnr_ssim(renders[i], frames[i], static[i]) for i in range(FRAMES)]
    assert np.allclose(per_frame["psnr_static_db"], [e[0] for e in expected]) and np.allclose(per_frame["ssim_static"], [e[1] for e in expected])
    # Off by at most 4 levels on static pixels (the black mover does not count): at least 20 log10(255 / 4) dB.
    assert row["psnr_static_db"] >= 20 * np.log10(255 / 4) - 1e-9 and row["psnr_static_db"] == pytest.approx(per_frame["psnr_static_db"].mean())
    assert row["render_mask_source"] == source and row["render_frames"] == FRAMES and math.isnan(row["lpips_static"])
    assert per_frame["keyframe"].sum() == FRAMES // KEYFRAME_EVERY and np.allclose(per_frame["static_fraction"], 1 - 20 / 192)


def test_alignment_parameter_reruns_only_evaluate(tmp_path):
    run(make_pipeline(tmp_path), stage="evaluate", seqs=[WITH_GT])
    se3 = make_pipeline(tmp_path, ["evaluate.align=se3"])
    plan, _ = se3.plan(stage="evaluate", seqs=[WITH_GT])
    assert [step.key for step in plan] == [("evaluate", WITH_GT)] and "parameters changed: evaluate.align" in plan[0].reasons
    run_sequential(se3, plan)
    row = metrics(se3, WITH_GT)
    assert row["align"] == "se3" and row["scale"] == 1.0 and row["ate_rmse_cm"] > 5.0  # the 0.4 scale stays


def test_only_evaluate_reports_unmatched_trajectory_and_bad_alignment(tmp_path):
    pipeline = make_pipeline(tmp_path)
    run(pipeline, stage="evaluate", seqs=[WITH_GT])
    # Replace the tracker's output by one on another clock, then evaluate alone.
    trajectory = pipeline.catalog.dataset("trajectory", WITH_GT)
    timestamps, poses = trajectory.load()
    trajectory.save((timestamps + 100.0, poses))
    with pytest.raises(StepFailed, match=r"only 0 of the 12 poses of .*trajectory\.txt match a pose of .*gt_poses\.parquet"):
        run(make_pipeline(tmp_path), only="evaluate", seqs=[WITH_GT], force=True)
    # A bad value is refused when the plan is made, before anything runs.
    with pytest.raises(CatalogError, match="evaluate.align is 'sim2'; allowed: one of se3, sim3, none"):
        run(make_pipeline(tmp_path, ["evaluate.align=sim2"]), only="evaluate", seqs=[WITH_GT])
