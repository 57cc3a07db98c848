"""The depth stage and ``tracking.depth_prior: network`` end to end through the engine, on a tiny toy sequence, with
Depth Anything V2 weights made by the parity fixture's rule (saved to a temporary .pth: no official weights here)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
import zarr

from ggd_flow.depth.config import DepthConfig
from ggd_flow.depth.depth_anything import DEPTH_ANYTHING_MODELS, DepthAnythingV2, fixture_rule_state_dict, predict_depth
from ggd_flow.depth.weights import load_depth_model
from ggd_flow.errors import InputDataError
from test_track_stage import SEQ, TOY, make_pipeline, plan_keys, run

pytestmark = pytest.mark.usefixtures("one_torch_thread")
FRAMES = 16
SEQUENCES = {SEQ: dict(TOY, frames=FRAMES)}
TRACK = ["tracking.masks=gt", "tracking.threads=1", "depth.batch_size=8"]
MAP = ["mapping.masks=gt", "mapping.uncertainty=false", "mapping.iterations_per_keyframe=1", "mapping.final_iterations=1",
       "mapping.depth=prior"]


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("weights") / "depth_anything_v2_vits.pth"
    torch.save(fixture_rule_state_dict(DepthAnythingV2(DEPTH_ANYTHING_MODELS["vits"]), 1000), path)
    return str(path)


@pytest.fixture(scope="module")
def network_run(tmp_path_factory, weights):
    """ingest -> depth (relative) -> track -> map with the network prior."""
    data_dir = tmp_path_factory.mktemp("depth_stage") / "data"
    overrides = TRACK + MAP + ["tracking.depth_prior=network", f"depth.weights={weights}"]
    pipeline = make_pipeline(data_dir, SEQUENCES, overrides)
    steps = run(pipeline, stage="map", seqs=[SEQ])
    assert steps == [("ingest", SEQ), ("depth", SEQ), ("track", SEQ), ("map", SEQ)]  # depth ran because track needs it
    return pipeline, overrides


def group_attrs(pipeline, name: str) -> dict:
    return dict(zarr.open_group(str(pipeline.catalog.dataset(name, SEQ).filepath), mode="r").attrs)


def test_depth_artifact_is_the_librarys_depth_at_the_frames_size(network_run, weights):
    pipeline, _ = network_run
    depth = zarr.open_array(str(pipeline.catalog.dataset("depth", SEQ).filepath), mode="r")
    frames = zarr.open_array(str(pipeline.catalog.dataset("frames", SEQ).filepath), mode="r")
    assert depth.shape == (FRAMES, *TOY["size"]) and depth.dtype == np.float32 and depth.chunks == (1, *TOY["size"])
    attrs = dict(depth.attrs)
    assert attrs["output"] == "relative" and attrs["head"] == "relative" and attrs["max_depth"] is None
    assert attrs["input_size"] == [84, 112] and attrs["frame_size"] == TOY["size"] and attrs["precision"] == "fp32"
    assert attrs["weights_file"] == "depth_anything_v2_vits.pth" and len(attrs["weights_sha256"]) == 64
    assert "units" in attrs and "preprocessing" in attrs
    model = load_depth_model(DepthConfig(weights=weights))
    assert model.weights_sha256 == attrs["weights_sha256"] and model.weights_path.name == attrs["weights_file"]
    np.testing.assert_allclose(depth[:3], predict_depth(model.module, frames[:3], None), rtol=1e-5, atol=1e-6)


def test_tracking_with_a_relative_network_prior(network_run):
    pipeline, _ = network_run
    _, poses = pipeline.catalog.dataset("trajectory", SEQ).load()
    assert poses.shape == (FRAMES, 4, 4) and np.isfinite(poses).all() and np.abs(poses[1:, :3, 3]).max() > 1e-3
    attrs = group_attrs(pipeline, "keyframe_depth")
    assert attrs["scale"].startswith("normalised")  # a relative prior fixes no scale
    affine = np.asarray(attrs["relative_prior_affine"])
    assert affine.shape == (len(attrs["keyframe_frames"]), 2) and np.isfinite(affine).all() and np.all(affine[:, 0] > 0)


def test_mapping_uses_the_aligned_network_prior(network_run):
    pipeline, _ = network_run
    assert pipeline.catalog.dataset("gaussians", SEQ).exists()
    manifest = pipeline.read_manifest(("map", SEQ))
    assert manifest["counts"]["gaussians"] > 0


def test_cached_and_only_on_demand(network_run):
    pipeline, overrides = network_run
    data_dir = pipeline.catalog.data_dir
    assert plan_keys(make_pipeline(data_dir, SEQUENCES, overrides), stage="map", seqs=[SEQ]) == []
    # Without a network prior nobody needs the depth stage: tracking alone re-runs.
    others = [o for o in overrides if not o.startswith("tracking.depth_prior")] + ["mapping.depth=tracked"]
    assert plan_keys(make_pipeline(data_dir, SEQUENCES, others), stage="track", seqs=[SEQ]) == [("track", SEQ)]
    # A depth parameter re-runs depth and what reads it.
    changed = make_pipeline(data_dir, SEQUENCES, overrides + ["depth.batch_size=3"])
    assert plan_keys(changed, stage="track", seqs=[SEQ]) == [("depth", SEQ), ("track", SEQ)]


def test_metric_head_gives_metric_tracking(network_run, tmp_path):
    pipeline, overrides = network_run
    data_dir = tmp_path / "data"
    shutil.copytree(pipeline.catalog.data_dir, data_dir)
    metric = make_pipeline(data_dir, SEQUENCES, overrides + ["depth.head=metric_hypersim"])
    assert run(metric, stage="track", seqs=[SEQ]) == [("depth", SEQ), ("track", SEQ)]
    depth = zarr.open_array(str(metric.catalog.dataset("depth", SEQ).filepath), mode="r")
    assert depth.attrs["output"] == "metric" and depth.attrs["max_depth"] == 20.0
    assert 0 < depth[:].min() and depth[:].max() < 20.0
    attrs = group_attrs(metric, "keyframe_depth")
    assert attrs["scale"].startswith("metric") and "relative_prior_affine" not in attrs


def test_missing_weights_stop_the_plan_naming_the_file(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    pipeline = make_pipeline(tmp_path / "data", SEQUENCES, TRACK + ["tracking.depth_prior=network"])
    with pytest.raises(InputDataError) as error:
        pipeline.plan(stage="track", seqs=[SEQ])
    message = str(error.value)
    assert f"depth[{SEQ}]" in message and "depth_anything_v2_vits.pth" in message
    assert str(tmp_path / "torch" / "hub" / "checkpoints") in message and "huggingface.co" in message
