"""Depth Anything V2 (ggd_flow.depth.depth_anything): the official layout, parity with the official forward on the
fixture's regenerated weights, strict loading, preprocessing, shapes and dtypes, bf16; and its checkpoints
(ggd_flow.depth.weights)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from ggd_flow.depth.config import DepthConfig
from ggd_flow.depth.depth_anything import (
    DEPTH_ANYTHING_MODELS,
    DepthAnythingV2,
    FusionBlock,
    ResidualConvUnit,
    build_depth_anything_v2,
    depth_input_size,
    fixture_rule_state_dict,
    frames_to_depth_input,
    predict_depth,
)
from ggd_flow.depth.weights import checkpoint_name, checkpoint_url, hub_checkpoints_dir, load_depth_model, missing_weights_message
from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.features.dinov2 import IMAGENET_MEAN, IMAGENET_STD
from ggd_flow.features.extract import for_inference

pytestmark = pytest.mark.usefixtures("one_torch_thread")
FIXTURE = "fixtures/depth_anything_v2/dav2_vits_parity.pt"


@pytest.fixture(scope="module")
def rule_weights() -> dict:
    """ViT-S weights by the fixture's rule (seed base 1000, as stored in the fixture): no ../shared needed."""
    return fixture_rule_state_dict(DepthAnythingV2(DEPTH_ANYTHING_MODELS["vits"]), 1000)


@pytest.fixture(scope="module")
def relative(rule_weights) -> DepthAnythingV2:
    return build_depth_anything_v2("vits", rule_weights)


@pytest.fixture
def fixture(shared_dir) -> dict:
    return torch.load(shared_dir / FIXTURE, weights_only=True)


def scaled_error(ours: torch.Tensor, official: torch.Tensor) -> float:
    """Max abs difference relative to the official output's magnitude (its max abs value)."""
    return float((ours - official).abs().max() / official.abs().max().clamp_min(1e-12))


# -- layout and parity ---------------------------------------------------------------------------------------
def test_state_dict_layout_is_the_official_one(fixture):
    with torch.device("meta"):
        model = DepthAnythingV2(DEPTH_ANYTHING_MODELS["vits"])
    assert [(key, list(value.shape), "float32") for key, value in model.state_dict().items()] == [tuple(k) for k in fixture["keys"]]
    config = fixture["config"]
    assert config["encoder"] == "vits" and list(DEPTH_ANYTHING_MODELS["vits"].layers) == config["intermediate_layers"]
    assert DEPTH_ANYTHING_MODELS["vits"].features == config["features"]
    assert list(DEPTH_ANYTHING_MODELS["vits"].out_channels) == config["out_channels"]


def test_rule_regenerates_the_fixture_weights(fixture, rule_weights):
    assert fixture["seed_base"] == 1000 and list(rule_weights) == [k for k, _, _ in fixture["keys"]]
    for key, value in rule_weights.items():
        assert value.dtype == torch.float32
        assert float(value.double().sum()) == pytest.approx(fixture["sums"][key], rel=1e-6, abs=1e-6), key


@pytest.mark.parametrize("case", ["126x168", "182x238"])
def test_parity_with_the_official_forward(fixture, rule_weights, relative, case):
    data = fixture["cases"][case]
    images = data["input"]  # [1, 3, H, W], non-square: the position embedding is resampled
    metric = build_depth_anything_v2("vits", rule_weights, max_depth=fixture["config"]["metric_max_depth"])
    with torch.inference_mode():
        tokens = relative.intermediate_tokens(images)
        assert scaled_error(relative(images), data["relative"]) <= 1e-4
        assert scaled_error(metric(images), data["metric"]) <= 1e-4
    assert scaled_error(torch.stack([t[:, 1:] for t in tokens]), data["intermediate_patch_tokens"]) <= 1e-4
    assert scaled_error(torch.stack([t[:, 0] for t in tokens]), data["intermediate_cls_tokens"]) <= 1e-4


def test_parity_can_fail(fixture, rule_weights):
    # Another resampling of the position embedding changes the output beyond the tolerance.
    data = fixture["cases"]["182x238"]
    model = build_depth_anything_v2("vits", rule_weights)
    model.pretrained.config = type(model.pretrained.config)(**dict(vars(model.pretrained.config), interpolate_offset=0.0))
    with torch.inference_mode():
        assert scaled_error(model(data["input"]), data["relative"]) > 1e-3


def test_intermediate_tokens_end_with_the_dinov2_features(relative):
    images = torch.randn(1, 3, 28, 42)
    with torch.inference_mode():
        last = relative.pretrained.intermediate_tokens(images, (11,))[0]
        assert torch.equal(last, relative.pretrained.normed_tokens(images))
        four = relative.intermediate_tokens(images)
    assert len(four) == 4 and all(t.shape == (1, 1 + 2 * 3, 384) for t in four)
    with pytest.raises(AssertionError, match="increasing block indices"):
        relative.pretrained.intermediate_tokens(images, (5, 2))


# -- strict loading ------------------------------------------------------------------------------------------
def test_wrong_checkpoints_are_refused_naming_every_bad_key(rule_weights):
    broken = dict(rule_weights)
    del broken["depth_head.scratch.refinenet4.resConfUnit1.conv1.weight"]
    broken["depth_head.projects.0.weight"] = torch.zeros(48, 384, 3, 3)
    broken["depth_head.readout_projects.0.0.weight"] = torch.zeros(1)
    with pytest.raises(InputDataError) as error:
        build_depth_anything_v2("vits", broken, source="my_depth.pth")
    message = str(error.value)
    assert "my_depth.pth" in message and "refinenet4.resConfUnit1.conv1.weight" in message
    assert "readout_projects.0.0.weight" in message and "(checkpoint [48, 384, 3, 3], model [48, 384, 1, 1])" in message
    assert "depth.encoder" in message


def test_a_vitb_checkpoint_does_not_load_as_vits(rule_weights):
    with torch.device("meta"):
        vitb = DepthAnythingV2(DEPTH_ANYTHING_MODELS["vitb"]).state_dict()
    with pytest.raises(InputDataError, match=r"wrong shapes \(\d+\): pretrained.cls_token \(checkpoint \[1, 1, 768\]"):
        build_depth_anything_v2("vits", vitb)


def test_bad_encoder_or_max_depth_is_refused(rule_weights):
    with pytest.raises(CatalogError, match="unknown Depth Anything V2 encoder 'vitg'"):
        build_depth_anything_v2("vitg", rule_weights)
    with pytest.raises(CatalogError, match="max_depth is -1"):
        build_depth_anything_v2("vits", rule_weights, max_depth=-1)


@pytest.mark.parametrize("encoder, blocks, width", [("vitb", 12, 768), ("vitl", 24, 1024)])
def test_larger_sizes_have_the_published_shapes(encoder, blocks, width):
    with torch.device("meta"):
        state = DepthAnythingV2(DEPTH_ANYTHING_MODELS[encoder]).state_dict()
    config = DEPTH_ANYTHING_MODELS[encoder]
    assert state["pretrained.pos_embed"].shape == (1, 37 * 37 + 1, width)
    assert f"pretrained.blocks.{blocks - 1}.ls2.gamma" in state and f"pretrained.blocks.{blocks}.norm1.weight" not in state
    assert state["depth_head.projects.3.weight"].shape == (config.out_channels[3], width, 1, 1)
    assert state["depth_head.scratch.output_conv1.weight"].shape == (config.features // 2, config.features, 3, 3)


# -- forward: shapes, dtypes, heads --------------------------------------------------------------------------
def test_forward_shapes_and_heads(rule_weights, relative):
    metric = build_depth_anything_v2("vits", rule_weights, max_depth=20.0)
    images = torch.randn(2, 3, 42, 56)
    with torch.inference_mode():
        rel, met = relative(images), metric(images)
    assert rel.shape == met.shape == (2, 42, 56) and rel.dtype == met.dtype == torch.float32
    assert (rel >= 0).all() and (met > 0).all() and (met < 20.0).all()
    assert not relative.is_metric and metric.is_metric


def test_forward_refuses_sizes_that_are_not_multiples_of_14(relative):
    with pytest.raises(AssertionError, match="multiples of 14"):
        relative(torch.zeros(1, 3, 40, 56))
    with pytest.raises(AssertionError, match=r"\[B, 3, H, W\]"):
        relative(torch.zeros(1, 1, 42, 56))


def test_batch_items_are_independent(relative):
    images = torch.randn(3, 3, 28, 28)
    with torch.inference_mode():
        together = relative(images)
        alone = relative(images[1:2])
    torch.testing.assert_close(together[1:2], alone, rtol=1e-5, atol=1e-5)


def test_fused_for_inference_is_the_same_function(relative):
    images = torch.randn(1, 3, 28, 42)
    fused = relative.fused_for_inference()
    assert fused.pretrained is not relative.pretrained and not any("gamma" in k for k in fused.state_dict())
    with torch.inference_mode():
        torch.testing.assert_close(fused(images), relative(images), rtol=1e-5, atol=1e-5)


def test_head_blocks_gradcheck():
    torch.manual_seed(0)
    unit, fusion = ResidualConvUnit(2).double(), FusionBlock(2).double()
    path = torch.randn(1, 2, 3, 4, dtype=torch.float64, requires_grad=True)
    skip = torch.randn(1, 2, 3, 4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(unit, (path,))
    assert torch.autograd.gradcheck(lambda p, s: fusion(p, s, (5, 7)), (path, skip))
    assert fusion(path, None, None).shape == (1, 2, 6, 8)  # no size: doubled


# -- preprocessing -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("frame_hw, input_size, expected", [
    ((240, 320), 518, (518, 686)),  # the official demo size: the shorter side reaches 518, the longer keeps the ratio
    ((240, 320), None, (238, 322)),  # the default: never enlarged, the shorter side rounded down to x14
    ((480, 640), 238, (238, 322)),
    ((320, 240), 518, (686, 518)),  # portrait
    ((100, 1000), 50, (56, 504)),  # 50 is no multiple of 14: rounded up, never below the size asked for
])
def test_input_size_follows_the_official_resize(frame_hw, input_size, expected):
    assert depth_input_size(frame_hw, input_size) == expected
    assert all(side % 14 == 0 for side in expected)


def test_preprocessing_matches_the_official_steps():
    frames = np.random.default_rng(0).integers(0, 256, (2, 60, 80, 3), dtype=np.uint8)
    images = frames_to_depth_input(frames, 28)
    assert images.shape == (2, 3, 28, 42) and images.dtype == torch.float32 and images.is_contiguous()
    for frame, image in zip(frames, images):
        # The official image2tensor: float64 in [0, 1], cv2 bicubic, ImageNet mean and std.
        official = (cv2.resize(frame / 255.0, (42, 28), interpolation=cv2.INTER_CUBIC) - IMAGENET_MEAN) / IMAGENET_STD
        np.testing.assert_allclose(image.permute(1, 2, 0).numpy(), official, atol=1e-6)


def test_preprocessing_refuses_wrong_frames():
    with pytest.raises(AssertionError, match="uint8"):
        frames_to_depth_input(np.zeros((1, 60, 80, 3), np.float32), None)
    with pytest.raises(AssertionError, match="smaller than one 14-pixel patch"):
        depth_input_size((10, 80), None)


def test_predict_depth_is_at_the_frames_size(relative):
    frames = np.random.default_rng(1).integers(0, 256, (2, 45, 61, 3), dtype=np.uint8)
    depth = predict_depth(relative, frames, None)
    assert depth.shape == (2, 45, 61) and depth.dtype == np.float32 and np.isfinite(depth).all()
    with torch.inference_mode():
        network = relative(frames_to_depth_input(frames, None))  # [2, 42, 56]
    # Bilinear with aligned corners keeps the corner values.
    np.testing.assert_allclose(depth[:, 0, 0], network[:, 0, 0].numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(depth[:, -1, -1], network[:, -1, -1].numpy(), rtol=1e-5, atol=1e-6)


def test_bf16_stays_close_to_fp32(rule_weights):
    """The whole network in bfloat16 (the features stage's ``bf16``): metric depth within a few percent."""
    metric = build_depth_anything_v2("vits", rule_weights, max_depth=20.0)
    frames = np.random.default_rng(2).integers(0, 256, (1, 56, 70, 3), dtype=np.uint8)
    exact = predict_depth(for_inference(metric, "fp32", torch.device("cpu")), frames, None)
    low = for_inference(metric, "bf16", torch.device("cpu"))
    assert all(parameter.dtype == torch.bfloat16 for parameter in low.parameters())
    approx = predict_depth(low, frames, None)
    relative_error = np.abs(approx - exact) / exact
    assert np.median(relative_error) < 0.02 and relative_error.max() < 0.15


# -- checkpoints ---------------------------------------------------------------------------------------------
def test_official_checkpoint_names_and_sources():
    assert checkpoint_name(DepthConfig()) == "depth_anything_v2_vits.pth"
    metric = DepthConfig(encoder="vitl", head="metric_vkitti")
    assert checkpoint_name(metric) == "depth_anything_v2_metric_vkitti_vitl.pth"
    assert checkpoint_url(DepthConfig()) == (
        "https://huggingface.co/depth-anything/Depth-Anything-V2-Small/resolve/main/depth_anything_v2_vits.pth")
    assert checkpoint_url(metric) == ("https://huggingface.co/depth-anything/Depth-Anything-V2-Metric-VKITTI-Large/"
                                      "resolve/main/depth_anything_v2_metric_vkitti_vitl.pth")
    assert metric.metric_max_depth == 80.0 and DepthConfig(head="metric_hypersim").metric_max_depth == 20.0
    assert DepthConfig(head="metric_hypersim", max_depth=10).metric_max_depth == 10.0 and DepthConfig().metric_max_depth is None


def test_hub_dir_is_torch_hub_s(monkeypatch, tmp_path):
    assert hub_checkpoints_dir() == __import__("pathlib").Path(torch.hub.get_dir()) / "checkpoints"
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    assert hub_checkpoints_dir() == tmp_path / "hub" / "checkpoints"


def test_missing_weights_name_the_file_the_source_and_where(monkeypatch, tmp_path):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    message = missing_weights_message(DepthConfig())
    assert "depth_anything_v2_vits.pth" in message and "huggingface.co/depth-anything/Depth-Anything-V2-Small" in message
    assert str(tmp_path / "hub" / "checkpoints") in message and "depth.weights" in message and "Apache-2.0" in message
    given = missing_weights_message(DepthConfig(weights=str(tmp_path / "nowhere.pth")))
    assert f"depth.weights is {tmp_path / 'nowhere.pth'}, which is not a file" in given
    with pytest.raises(InputDataError, match="depth_anything_v2_vits.pth"):
        load_depth_model(DepthConfig())


def test_unreadable_checkpoints_are_refused_naming_the_file(tmp_path):
    # A good checkpoint loads in tests/test_depth_stage.py; bf16 casting is for_inference's (test_bf16_stays_close_to_fp32).
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(InputDataError, match="cannot read the Depth Anything V2 vits relative checkpoint .*garbage.pth"):
        load_depth_model(DepthConfig(weights=str(garbage)))
    torch.save([1, 2], garbage)
    with pytest.raises(InputDataError, match="holds a list, not a state_dict"):
        load_depth_model(DepthConfig(weights=str(garbage)))


@pytest.mark.parametrize("values, words", [
    ({"encoder": "vitg"}, "depth.encoder is 'vitg'"),
    ({"head": "metric"}, "depth.head is 'metric'"),
    ({"precision": "bf16-autocast"}, "depth.precision is 'bf16-autocast'"),
    ({"batch_size": 0}, "depth.batch_size is 0"),
    ({"input_size": 10}, "depth.input_size is 10"),
    ({"max_depth": 20}, "depth.max_depth is set but depth.head is relative"),
    ({"head": "metric_vkitti", "max_depth": -3}, "depth.max_depth is -3"),
    ({"weights": ""}, "depth.weights is ''"),
    ({"colour": 1}, "colour"),
])
def test_config_rejects_bad_values_naming_the_key(values, words):
    with pytest.raises(CatalogError, match=words.replace(".", r"\.").replace("(", r"\(")):
        DepthConfig.from_params(values)
