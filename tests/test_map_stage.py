"""The real map stage (and evaluate's rendering half) through the engine on a tiny generated toy sequence.

Ground-truth masks (``tracking.masks: gt``, which ``mapping.masks`` follows) keep flow and masks out of the plan;
the features stage runs for the uncertainty MLP.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
import zarr

from ggd_flow.engine.catalog import load_catalog
from ggd_flow.engine.parallel import run_sequential
from ggd_flow.engine.runner import Pipeline, StepFailed
from ggd_flow.errors import CatalogError
from ggd_flow.mapping.mapper import LOG_COLUMNS
from ggd_flow.mapping.ply import PLY_PROPERTIES, read_gaussian_ply
from ggd_flow.metrics.lpips_weights import lpips_files
from stages import evaluate

sys.path.insert(0, str(Path(__file__).parent / "data"))
from make_lpips_reference import rule_weights  # noqa: E402  (the LPIPS fixture's weight rule)

ROOT = Path(__file__).resolve().parents[1]
SEQ = "tiny_map"
FRAMES, HW = 16, (96, 128)
TOY = {"source": "toy", "seed": 3, "frames": FRAMES, "size": list(HW), "fps": 15, "speed": 1.0, "shake": 0.0, "movers": 1}
STEPS_PER_KEYFRAME, FINAL_STEPS = 6, 30
OVERRIDES = ["tracking.masks=gt", f"mapping.iterations_per_keyframe={STEPS_PER_KEYFRAME}", f"mapping.final_iterations={FINAL_STEPS}"]


def make_pipeline(data_dir: Path, overrides: list[str]) -> Pipeline:
    extra = data_dir.parent / f"{data_dir.name}.catalog.yaml"
    extra.write_text(yaml.safe_dump({"sequences": {SEQ: TOY}}))
    return Pipeline(load_catalog([ROOT / "catalog.yaml", extra], list(overrides), data_dir))


def run(pipeline: Pipeline, **selection) -> list:
    plan, _ = pipeline.plan(**selection)
    run_sequential(pipeline, plan)
    return [step.key for step in plan]


def load(pipeline: Pipeline, name: str):
    return pipeline.catalog.dataset(name, SEQ).load()


@pytest.fixture(scope="module")
def mapped(tmp_path_factory) -> Pipeline:
    pipeline = make_pipeline(tmp_path_factory.mktemp("map_stage") / "data", OVERRIDES)
    steps = run(pipeline, stage="evaluate", seqs=[SEQ])
    assert steps == [("ingest", SEQ), ("features", SEQ), ("track", SEQ), ("map", SEQ), ("evaluate", SEQ)]
    return pipeline


def test_point_cloud_is_a_standard_3dgs_ply(mapped):
    path = mapped.catalog.dataset("gaussians", SEQ).filepath
    assert path.name == "point_cloud.ply"
    header = path.read_bytes()[:8192].split(b"end_header")[0].decode("ascii").splitlines()
    assert [line.split()[-1] for line in header if line.startswith("property")] == list(PLY_PROPERTIES)
    gaussians = read_gaussian_ply(path)
    count = json.loads((mapped.catalog.data_dir / "manifests" / "map" / f"{SEQ}.json").read_text())["counts"]["gaussians"]
    assert len(gaussians["means"]) == count > 100
    assert all(np.isfinite(array).all() for array in gaussians.values())
    assert ((gaussians["opacities"] > 0) & (gaussians["opacities"] < 1)).all() and (gaussians["scales"] > 0).all()
    assert np.allclose(np.linalg.norm(gaussians["quats"], axis=1), 1.0, atol=1e-5)
    assert ((gaussians["colors_rgb"] >= -1e-6) & (gaussians["colors_rgb"] <= 1 + 1e-6)).all()


def test_renders_and_uncertainty_cover_every_frame(mapped):
    frames = load(mapped, "frames")
    renders = load(mapped, "renders")
    assert renders["rgb"].shape == frames.shape and renders["rgb"].dtype == np.uint8
    assert renders["depth"].shape == frames.shape[:3] and renders["depth"].dtype == np.float32
    depth = renders["depth"][:]
    assert (depth > 0).mean() > 0.9 and np.isfinite(depth).all()
    uncertainty = load(mapped, "uncertainty")["uncertainty"]
    assert uncertainty.shape == frames.shape[:3] and uncertainty.dtype == np.float16
    assert (uncertainty[:].astype(np.float32) > 0).all()
    assert "keyframe_frames" in dict(renders["rgb"].attrs)


def test_mapping_log_has_one_row_per_step(mapped):
    log = load(mapped, "mapping_log")
    keyframes = len(load(mapped, "keyframes"))
    assert list(log.columns) == list(LOG_COLUMNS)
    assert len(log) == keyframes * STEPS_PER_KEYFRAME + FINAL_STEPS
    assert (log["phase"] == "final").sum() == FINAL_STEPS and log["seconds"].is_monotonic_increasing
    assert np.isfinite(log["loss"]).all()


def test_evaluate_scores_the_renders_on_static_pixels(mapped):
    row = load(mapped, "metrics").iloc[0]
    assert row["render_mask_source"] == "gt" and row["render_frames"] == FRAMES
    assert row["psnr_static_db"] > 20.0 and 0.5 < row["ssim_static"] <= 1.0
    if not lpips_files("alex", None, None).available():  # the catalog's default LPIPS, on this machine
        assert math.isnan(row["lpips_static"]) and lpips_files("alex", None, None).missing_reason() in row["note"]
    assert math.isfinite(row["map_wall_s"]) and row["map_wall_s"] > 0
    per_frame = load(mapped, "render_metrics")
    assert len(per_frame) == FRAMES and per_frame["keyframe"].sum() == len(load(mapped, "keyframes"))
    assert row["psnr_static_db"] == pytest.approx(per_frame["psnr_static_db"].mean())


def test_second_run_is_a_noop_and_mapping_params_rerun_map_and_evaluate(mapped):
    data_dir = mapped.catalog.data_dir
    assert run(make_pipeline(data_dir, OVERRIDES), stage="evaluate", seqs=[SEQ]) == []
    plan, _ = make_pipeline(data_dir, OVERRIDES + ["mapping.lambda_ssim=0.5"]).plan(stage="evaluate", seqs=[SEQ])
    assert [step.key for step in plan] == [("map", SEQ), ("evaluate", SEQ)]
    assert "parameters changed: mapping.lambda_ssim" in plan[0].reasons


def test_lpips_with_weights_the_user_brings(mapped, tmp_path):
    fixture = torch.load(ROOT / "tests" / "data" / "lpips_reference.pt", weights_only=True)
    backbone, heads = rule_weights(fixture["nets"]["alex"]["keys"])
    torch.save(backbone, tmp_path / "alexnet.pth")
    torch.save(heads, tmp_path / "alex_heads.pth")
    data_dir = tmp_path / "data"
    shutil.copytree(mapped.catalog.data_dir, data_dir)
    weights = [f"evaluate.lpips_backbone={tmp_path / 'alexnet.pth'}", f"evaluate.lpips_heads={tmp_path / 'alex_heads.pth'}"]
    pipeline = make_pipeline(data_dir, OVERRIDES + weights)
    assert run(pipeline, stage="evaluate", seqs=[SEQ]) == [("evaluate", SEQ)]  # nothing upstream reruns
    row, per_frame = load(pipeline, "metrics").iloc[0], load(pipeline, "render_metrics")
    assert "LPIPS" not in row["note"] and np.isfinite(per_frame["lpips_static"]).all()
    assert row["lpips_static"] == pytest.approx(per_frame["lpips_static"].mean()) and row["lpips_static"] > 0
    torch.save({**backbone, "features.0.weight": torch.zeros(1)}, tmp_path / "alexnet.pth")  # a changed file reruns evaluate
    with pytest.raises(StepFailed, match="features.0.weight is"):
        run(make_pipeline(data_dir, OVERRIDES + weights), stage="evaluate", seqs=[SEQ])
    off = make_pipeline(data_dir, OVERRIDES + ["evaluate.lpips=none"])
    assert run(off, stage="evaluate", seqs=[SEQ]) == [("evaluate", SEQ)]
    assert evaluate.LPIPS_OFF_NOTE in load(off, "metrics").iloc[0]["note"]


def test_ablation_switches_run(mapped, tmp_path):
    data_dir = tmp_path / "data"
    shutil.copytree(mapped.catalog.data_dir, data_dir)
    overrides = OVERRIDES + ["mapping.uncertainty=false", "mapping.adaptive_ssim=false", "mapping.knn_fill=false", "mapping.final_iterations=2"]
    pipeline = make_pipeline(data_dir, overrides)
    assert run(pipeline, stage="map", seqs=[SEQ]) == [("map", SEQ)]
    uncertainty = zarr.open_group(str(pipeline.catalog.dataset("uncertainty", SEQ).filepath), mode="r")["uncertainty"][:]
    assert (uncertainty == 1).all()  # U = 1 without the uncertainty model


def test_depth_prior_without_one_is_refused(mapped, tmp_path):
    data_dir = tmp_path / "data"
    shutil.copytree(mapped.catalog.data_dir, data_dir)
    with pytest.raises(StepFailed, match="mapping.depth is prior but tracking.depth_prior is none") as error:
        run(make_pipeline(data_dir, OVERRIDES + ["mapping.depth=prior"]), stage="map", seqs=[SEQ])
    assert isinstance(error.value.cause, CatalogError)
    # The failed step left the earlier map in place, whole.
    assert read_gaussian_ply(make_pipeline(data_dir, OVERRIDES).catalog.dataset("gaussians", SEQ).filepath)["means"].shape[0] > 0


def test_depth_prior_maps_at_metric_scale(mapped, tmp_path):
    data_dir = tmp_path / "data"
    shutil.copytree(mapped.catalog.data_dir, data_dir)
    pipeline = make_pipeline(data_dir, OVERRIDES + ["tracking.depth_prior=gt", "mapping.depth=prior"])
    assert run(pipeline, stage="map", seqs=[SEQ]) == [("track", SEQ), ("map", SEQ)]
    rendered = zarr.open_group(str(pipeline.catalog.dataset("renders", SEQ).filepath), mode="r")["depth"][:]
    truth = load(pipeline, "gt_depth")[:]
    known = (rendered > 0) & (truth > 0)
    assert np.median(np.abs(rendered[known] - truth[known]) / truth[known]) < 0.1


@pytest.mark.parametrize("override, message", [
    ("mapping.masks=sam", "mapping.masks is 'sam'"),
    ("mapping.sample_stride=0", "mapping.sample_stride is 0"),
])
def test_bad_mapping_parameters_are_refused(mapped, tmp_path, override, message):
    data_dir = tmp_path / "data"
    shutil.copytree(mapped.catalog.data_dir, data_dir)
    with pytest.raises((StepFailed, CatalogError), match=message):
        run(make_pipeline(data_dir, OVERRIDES + [override]), stage="map", seqs=[SEQ])
