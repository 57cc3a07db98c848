"""Backbone loading by name, weights resolution, batched extraction and the features stage."""

from __future__ import annotations

import os
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from ggd_flow.engine.catalog import load_catalog
from ggd_flow.engine.datasets import create_zarr_array
from ggd_flow.engine.stage import StepContext
from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.features.alike import build_alike, patch_descriptors_reference
from ggd_flow.features.dinov2 import DINOV2_MODELS, DinoVisionTransformer
from ggd_flow.features.extract import (
    SHIPPED_WEIGHTS_DIR,
    Backbone,
    FeatureConfig,
    compile_backbone,
    extract_patch_features,
    frames_to_input,
    load_backbone,
    resolve_weights,
    sha256_of_file,
)
from stages.features import STAGE

ROOT = Path(__file__).resolve().parents[1]


def random_frames(count: int, height: int, width: int, seed: int = 0) -> np.ndarray:  # [N, H, W, 3] uint8
    return np.random.default_rng(seed).integers(0, 256, (count, height, width, 3), dtype=np.uint8)


def catalog_feature_params() -> dict:
    return yaml.safe_load((ROOT / "catalog.yaml").read_text())["params"]["features"]


def test_catalog_defaults_parse_and_are_the_offline_backbone():
    config = FeatureConfig.from_params(catalog_feature_params())
    assert config == FeatureConfig()
    assert config.backbone == "alike-n" and config.weights is None


def test_null_batch_size_is_the_backbones_default():
    assert FeatureConfig().frames_per_batch((240, 320)) == 8  # alike-n: memory-bound, larger batches leave the cache
    vits = FeatureConfig(backbone="dinov2_vits14")
    assert vits.frames_per_batch((224, 294)) == vits.frames_per_batch((240, 320)) == 16  # 337 and 375 tokens
    assert vits.frames_per_batch((384, 512)) == 6  # 973 tokens
    assert FeatureConfig(backbone="dinov2_vitb14").frames_per_batch((240, 320)) == 8  # twice as wide
    assert vits.frames_per_batch((1400, 1400)) == 1  # 10,001 tokens: never zero
    assert FeatureConfig(backbone="dinov2_vits14", batch_size=4).frames_per_batch((384, 512)) == 4


@pytest.mark.parametrize(
    "override, match",
    [({"backbone": "resnet50"}, "features.backbone"), ({"device": "tpu"}, "features.device"),
     ({"batch_size": 0}, "features.batch_size"), ({"batch_size": 2.5}, "features.batch_size"),
     ({"batch_size": "8"}, "features.batch_size"), ({"colour": 1}, r"\['colour'\] in params.features"),
     ({"backbone": "dinov2_vits14", "patch_size": 16}, "features.patch_size"),
     ({"precision": "fp16"}, "features.precision"), ({"autocast_bf16": True}, r"\['autocast_bf16'\] in params.features"),
     ({"compile": "yes"}, "features.compile")],
)
def test_bad_parameters_are_named(override, match):
    with pytest.raises(CatalogError, match=match):
        FeatureConfig.from_params({**catalog_feature_params(), **override})


def test_missing_dinov2_weights_say_which_file_and_where(tmp_path):
    with pytest.raises(InputDataError) as error:
        resolve_weights("dinov2_vits14_reg", None, hub_dir=tmp_path)
    message = str(error.value)
    assert "dinov2_vits14_reg4_pretrain.pth" in message and str(tmp_path / "checkpoints") in message
    assert "https://dl.fbaipublicfiles.com/dinov2/dinov2_vits14/dinov2_vits14_reg4_pretrain.pth" in message
    assert "features.weights" in message


def test_hub_cache_follows_torch_home(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    (tmp_path / "hub" / "checkpoints").mkdir(parents=True)
    expected = tmp_path / "hub" / "checkpoints" / "dinov2_vitb14_pretrain.pth"
    expected.write_bytes(b"")
    assert resolve_weights("dinov2_vitb14", None) == expected


def test_weights_path_and_unshipped_alike(tmp_path):
    assert resolve_weights("alike-n", None) == SHIPPED_WEIGHTS_DIR / "alike-n.pth"
    with pytest.raises(InputDataError, match="features.weights is .*nothing.pth, which is not a file"):
        resolve_weights("alike-n", tmp_path / "nothing.pth")
    with pytest.raises(InputDataError, match="alike-t.pth .* set features.weights"):
        resolve_weights("alike-t", None)


def test_wrong_dinov2_file_is_rejected_with_its_keys(shared_dir, tmp_path):
    # A one-block checkpoint in the hub cache under the ViT-S/14 name: 11 blocks are missing.
    fixture = torch.load(shared_dir / "fixtures" / "dinov2" / "dinov2_vits14_depth1_parity.pt", weights_only=True)
    (tmp_path / "checkpoints").mkdir()
    path = tmp_path / "checkpoints" / "dinov2_vits14_pretrain.pth"
    torch.save(fixture["state_dict"], path)
    with pytest.raises(InputDataError) as error:
        load_backbone("dinov2_vits14", hub_dir=tmp_path)
    assert str(path) in str(error.value) and "blocks.1.norm1.weight" in str(error.value)
    assert f"missing keys ({11 * len([k for k in fixture['state_dict'] if k.startswith('blocks.0.')])})" in str(error.value)
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(InputDataError, match="cannot read the dinov2_vits14 checkpoint"):
        load_backbone("dinov2_vits14", hub_dir=tmp_path)


def test_dinov2_from_hub_cache_extracts_layernormed_tokens(tmp_path):
    torch.manual_seed(0)
    model = DinoVisionTransformer(DINOV2_MODELS["dinov2_vits14"][0])
    for parameter in model.parameters():
        torch.nn.init.normal_(parameter, std=0.02)
    (tmp_path / "checkpoints").mkdir()
    path = tmp_path / "checkpoints" / "dinov2_vits14_pretrain.pth"
    torch.save(model.state_dict(), path)
    backbone = load_backbone("dinov2_vits14", hub_dir=tmp_path)
    assert backbone.weights_path == path and backbone.weights_sha256 == sha256_of_file(path)
    frames = random_frames(2, 60, 80)
    features = extract_patch_features(backbone, frames, 14)
    assert features.shape == (2, 4, 5, 384) and features.dtype == np.float32
    # The input is ImageNet-normalised before the network.
    mean, std = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    with torch.inference_mode():
        expected = model.eval()((frames_to_input(frames, 14) - mean) / std).permute(0, 2, 3, 1).numpy()
    assert np.abs(features - expected).max() <= 1e-5


def test_frames_to_input_resizes_to_patch_multiples():
    images = frames_to_input(random_frames(2, 61, 90), 14)
    assert images.shape == (2, 3, 56, 84) and images.dtype == torch.float32
    assert 0 <= images.min() and images.max() <= 1
    exact = random_frames(1, 28, 42)
    assert torch.equal(frames_to_input(exact, 14)[0, 0], torch.from_numpy(exact[0, :, :, 0]).float() / 255)
    with pytest.raises(AssertionError, match="uint8"):
        frames_to_input(exact.astype(np.float32), 14)


def test_alike_extraction_is_the_pooled_reference_and_batch_independent():
    backbone = load_backbone("alike-n")
    frames = random_frames(3, 61, 90)
    features = extract_patch_features(backbone, frames, 14)
    assert features.shape == (3, 4, 6, 128) and features.dtype == np.float32
    plain = build_alike("alike-n", torch.load(SHIPPED_WEIGHTS_DIR / "alike-n.pth", weights_only=True))
    with torch.inference_mode():
        reference = patch_descriptors_reference(plain, frames_to_input(frames, 14), 14)
    assert np.abs(features - reference.permute(0, 2, 3, 1).numpy()).max() <= 1e-5
    assert np.abs(extract_patch_features(backbone, frames[2:], 14) - features[2:]).max() <= 1e-5


@pytest.mark.parametrize("precision", ["bf16-autocast", "bf16"])
def test_bf16_accuracy_on_real_frames(shared_dir, precision):
    import cv2

    paths = sorted((shared_dir / "data" / "tum" / "fr2_desk_20" / "rgb").glob("*.png"))[:2]
    frames = np.stack([cv2.resize(cv2.imread(str(p))[:, :, ::-1], (320, 240), interpolation=cv2.INTER_AREA) for p in paths])
    exact = extract_patch_features(load_backbone("alike-n"), frames, 14)
    approx = extract_patch_features(load_backbone("alike-n", precision=precision), frames, 14)
    assert approx.dtype == np.float32 and np.abs(approx - exact).max() > 0
    cosine = (exact * approx).sum(-1)  # both unit vectors
    assert cosine.mean() > 0.995 and cosine.min() > 0.95
    # Consecutive frames of a static scene (camera moved ~2 cm): the same patch is more alike than other patches.
    same_place = (exact[0] * exact[1]).sum(-1).mean()
    elsewhere = (exact[0] * np.roll(exact[1], 5, axis=1)).sum(-1).mean()
    assert same_place > elsewhere + 0.1


def tiny_dinov2_backbone(precision: str) -> Backbone:
    """A two-block DINOv2 with random weights: the real module tree, cheap to compile."""
    from ggd_flow.features.dinov2 import DinoV2Config
    from ggd_flow.features.extract import for_inference

    torch.manual_seed(0)
    module = DinoVisionTransformer(DinoV2Config(embed_dim=64, depth=2, num_heads=2, img_size=56))
    for parameter in module.parameters():
        torch.nn.init.normal_(parameter, std=0.1)
    module = for_inference(module, precision, torch.device("cpu"))
    return Backbone("dinov2_vits14", module, Path("<random>"), "", 64, torch.device("cpu"), precision)


HAS_CXX = any(shutil.which(name) for name in (os.environ.get("CXX", "g++"), "g++", "c++", "clang++"))


@pytest.mark.skipif(not HAS_CXX, reason="torch.compile (inductor) needs a C++ compiler")
@pytest.mark.parametrize("make_backbone", [lambda: load_backbone("alike-n"), lambda: tiny_dinov2_backbone("bf16")],
                         ids=["alike-n fp32", "dinov2 bf16"])
def test_compiled_backbone_matches_eager_and_pads_short_batches(make_backbone):
    eager = make_backbone()
    compiled = compile_backbone(eager, batch_size=3)
    frames = random_frames(3, 61, 90)
    expected = extract_patch_features(eager, frames, 14)
    tolerance = 1e-5 if eager.precision == "fp32" else 0.05 * np.abs(expected).max()  # bf16: rounding of fused ops
    assert np.abs(extract_patch_features(compiled, frames, 14) - expected).max() <= tolerance
    # The last, shorter batch of a sequence is padded to the compiled size, and only its own frames come back.
    short = extract_patch_features(compiled, frames[:2], 14)
    assert short.shape == (2, *expected.shape[1:]) and np.abs(short - expected[:2]).max() <= tolerance


def test_failed_compile_names_the_option_to_turn_off():
    def no_compiler(images, patch_size):
        raise RuntimeError("InvalidCxxCompiler: No working C++ compiler found")

    backbone = replace(load_backbone("alike-n"), compiled_forward=no_compiler, compiled_batch=2)
    with pytest.raises(CatalogError, match="set features.compile=false"):
        extract_patch_features(backbone, random_frames(1, 28, 28), 14)


def make_context(tmp_path: Path, frames: np.ndarray, **feature_params) -> StepContext:
    catalog = load_catalog(data_dir=tmp_path / "data")
    create_zarr_array(catalog.dataset("frames", "toy_walker").filepath, None, frames.shape, "uint8", {"size": list(frames.shape[1:3])})[:] = frames
    return StepContext(
        stage=STAGE, seq="toy_walker", catalog=catalog,
        params={"features": {**catalog.params["features"], **feature_params}},
        temp_outputs={"features": tmp_path / "out" / "features.zarr"},
    )


def test_stage_writes_float16_frame_chunks_with_attributes(tmp_path):
    import zarr

    frames = random_frames(5, 56, 75)
    ctx = make_context(tmp_path, frames, batch_size=2)
    assert STAGE.run(ctx) == {"frames": 5, "feature_dim": 128}
    out = zarr.open_array(str(tmp_path / "out" / "features.zarr"), mode="r")
    assert out.shape == (5, 4, 5, 128) and out.dtype == np.float16 and out.chunks == (1, 4, 5, 128)
    attrs = dict(out.attrs)
    assert attrs["backbone"] == "alike-n" and attrs["weights_sha256"] == sha256_of_file(SHIPPED_WEIGHTS_DIR / "alike-n.pth")
    assert attrs["input_size"] == [56, 70] and attrs["patch_grid"] == [4, 5] and attrs["frame_size"] == [56, 75]
    assert attrs["patch_size"] == 14 and attrs["precision"] == "fp32" and "L2" in attrs["normalisation"]["output"]
    assert attrs["compiled"] is False and attrs["batch_size"] == 2
    expected = extract_patch_features(load_backbone("alike-n"), frames, 14)
    assert np.abs(out[:].astype(np.float32) - expected).max() < 2e-3  # float16 rounding of unit vectors


def test_stage_without_dinov2_weights_stops_with_instructions(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    ctx = make_context(tmp_path, random_frames(1, 28, 28), backbone="dinov2_vits14")
    with pytest.raises(InputDataError, match="dinov2_vits14_pretrain.pth"):
        STAGE.run(ctx)
    assert not (tmp_path / "out" / "features.zarr").exists()


@pytest.mark.skipif(not HAS_CXX, reason="torch.compile (inductor) needs a C++ compiler")
def test_stage_with_compile_records_it_and_matches_eager(tmp_path):
    import zarr

    frames = random_frames(3, 56, 75)
    ctx = make_context(tmp_path, frames, batch_size=2, compile=True)  # batches of 2 and 1 (padded)
    STAGE.run(ctx)
    out = zarr.open_array(str(tmp_path / "out" / "features.zarr"), mode="r")
    assert out.attrs["compiled"] is True
    expected = extract_patch_features(load_backbone("alike-n"), frames, 14)
    assert np.abs(out[:].astype(np.float32) - expected).max() < 2e-3
