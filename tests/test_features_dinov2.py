"""DINOv2: official key layout, parity with the official forward, strict loading, shapes."""

from __future__ import annotations

import json

import pytest
import torch

from ggd_flow.errors import InputDataError
from ggd_flow.features.dinov2 import DINOV2_MODELS, DinoVisionTransformer, build_dinov2

PARITY_FILES = ("dinov2_vits14_depth1_parity.pt", "dinov2_vits14_reg_depth1_parity.pt")


def load_fixture(shared_dir, file_name: str) -> dict:
    return torch.load(shared_dir / "fixtures" / "dinov2" / file_name, weights_only=True)


def meta_model(name: str) -> DinoVisionTransformer:
    """The registry's architecture built without allocating memory (ViT-L has 300M parameters)."""
    with torch.device("meta"):
        return DinoVisionTransformer(DINOV2_MODELS[name][0])


@pytest.mark.parametrize("file_name", PARITY_FILES)
def test_parity_with_official_forward(shared_dir, file_name):
    fixture = load_fixture(shared_dir, file_name)
    model = build_dinov2(fixture["config"], fixture["state_dict"])
    registers = fixture["config"]["num_register_tokens"]
    for case in fixture["cases"]:
        images = case["input"]  # [1, 3, H, W], non-square: the position embedding is resampled
        assert images.shape[-1] != images.shape[-2]
        with torch.inference_mode():
            tokens = model.normed_tokens(images)
            features = model(images)
        assert (tokens[:, 1 + registers :] - case["x_norm_patchtokens"]).abs().max() <= 1e-4
        assert (tokens[:, 0] - case["x_norm_clstoken"]).abs().max() <= 1e-4
        assert features.shape == case["intermediate_last_reshaped"].shape
        assert (features - case["intermediate_last_reshaped"]).abs().max() <= 1e-4


def test_parity_depends_on_the_interpolation_variant(shared_dir):
    # The two position-embedding resampling variants differ measurably: the parity test can fail.
    fixture = load_fixture(shared_dir, PARITY_FILES[0])
    case = fixture["cases"][1]
    wrong = build_dinov2(dict(fixture["config"], interpolate_offset=0.0), fixture["state_dict"])
    with torch.inference_mode():
        assert (wrong(case["input"]) - case["intermediate_last_reshaped"]).abs().max() > 1e-3


@pytest.mark.parametrize("name", ["dinov2_vits14", "dinov2_vits14_reg", "dinov2_vitb14"])
def test_state_dict_layout_is_the_official_one(shared_dir, name):
    manifest = json.loads((shared_dir / "fixtures" / "dinov2" / "dinov2_state_dict_manifest.json").read_text())[name]
    ours = {key: list(value.shape) for key, value in meta_model(name).state_dict().items()}
    assert list(ours) == list(manifest)
    assert ours == manifest


@pytest.mark.parametrize("name", sorted(DINOV2_MODELS))
def test_every_registered_model_has_the_published_shape(name):
    config = DINOV2_MODELS[name][0]
    state = meta_model(name).state_dict()
    assert state["pos_embed"].shape == (1, 37 * 37 + 1, config.embed_dim)
    assert f"blocks.{config.depth - 1}.ls2.gamma" in state and f"blocks.{config.depth}.norm1.weight" not in state
    assert ("register_tokens" in state) == name.endswith("_reg")
    assert DINOV2_MODELS[name][1] == name.replace("_reg", "_reg4") + "_pretrain.pth"


def test_missing_and_mis_shaped_keys_are_named(shared_dir):
    fixture = load_fixture(shared_dir, PARITY_FILES[0])
    broken = dict(fixture["state_dict"])
    del broken["blocks.0.ls1.gamma"]
    broken["norm.weight"] = torch.zeros(100)
    broken["head.weight"] = torch.zeros(3)
    with pytest.raises(InputDataError) as error:
        build_dinov2(fixture["config"], broken, source="my.pth")
    message = str(error.value)
    assert "my.pth" in message and "blocks.0.ls1.gamma" in message and "head.weight" in message
    assert "norm.weight (checkpoint [100], model [384])" in message


def test_a_deeper_config_rejects_a_shallow_checkpoint(shared_dir):
    fixture = load_fixture(shared_dir, PARITY_FILES[0])
    with pytest.raises(InputDataError, match=r"missing keys .*blocks\.1\.norm1\.weight"):
        build_dinov2(dict(fixture["config"], depth=2), fixture["state_dict"])


def test_unknown_config_key_is_rejected(shared_dir):
    fixture = load_fixture(shared_dir, PARITY_FILES[0])
    with pytest.raises(ValueError, match="ffn_layer"):
        build_dinov2(dict(fixture["config"], ffn_layer="swiglu"), fixture["state_dict"])


def test_shapes_dtype_and_batch_independence(shared_dir):
    fixture = load_fixture(shared_dir, PARITY_FILES[1])
    model = build_dinov2(fixture["config"], fixture["state_dict"])
    images = torch.randn(2, 3, 42, 70, generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():
        batched = model(images)
        single = model(images[1:])
    assert batched.shape == (2, 384, 3, 5) and batched.dtype == torch.float32
    assert (batched[1:] - single).abs().max() <= 1e-5
    with pytest.raises(AssertionError, match="multiples of 14"):
        model(torch.zeros(1, 3, 40, 70))


def test_layer_scale_folding_keeps_the_function(shared_dir):
    fixture = load_fixture(shared_dir, PARITY_FILES[0])
    model = build_dinov2(fixture["config"], fixture["state_dict"])
    fused = model.fused_for_inference()
    assert not any("gamma" in key for key in fused.state_dict()) and any("gamma" in key for key in model.state_dict())
    for case in fixture["cases"]:
        with torch.inference_mode():
            assert (fused(case["input"]) - model(case["input"])).abs().max() <= 1e-5
    assert any("gamma" in key for key in model.state_dict())  # the original is untouched


@pytest.mark.parametrize("precision", ["bf16-autocast", "bf16"])
def test_bf16_stays_close_to_fp32(shared_dir, precision):
    fixture = load_fixture(shared_dir, PARITY_FILES[0])
    model = build_dinov2(fixture["config"], fixture["state_dict"])
    images = fixture["cases"][0]["input"]
    with torch.inference_mode():
        reference = model(images)
        if precision == "bf16":
            approx = model.fused_for_inference().to(torch.bfloat16)(images.to(torch.bfloat16))
            assert approx.dtype == torch.bfloat16
        else:
            with torch.autocast("cpu", dtype=torch.bfloat16):
                approx = model(images)
    cosine = torch.nn.functional.cosine_similarity(approx.float(), reference, dim=1)
    assert cosine.min() > 0.99
    assert (approx.float() - reference).abs().max() > 0  # it really ran in reduced precision
