"""GMM training and inference: losses, clips, augmentation, determinism, resume, checkpoints, refusal."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from ggd_flow.errors import CatalogError, GGDError
from ggd_flow.motion.gmm import GMM, GMMConfig
from ggd_flow.motion.infer import ModelMismatchError, check_compatible, evaluate_gmm, load_gmm, predict_sequence
from ggd_flow.motion.clips import (
    augment_clip,
    crop_clip,
    clip_frames,
    draw_sequence,
    fed_back_prior,
    perturbed_prior,
    queue_indices,
    read_clip,
    sample_batch,
)
from ggd_flow.motion.fit import ResumeFile, fit_motion_model
from ggd_flow.motion.losses import bce_loss, combined_loss, dice_loss, l1_loss
from ggd_flow.motion.train import EarlyStopping, train_gmm
from ggd_flow.motion.training_config import GMMTrainingParams, TrainConfig
from ggd_flow.motion.training_data import (
    TrainingSequence,
    check_feature_attributes,
    check_split,
    load_training_sequence,
)

ROOT = Path(__file__).resolve().parents[1]
TINY = GMMConfig(feature_dim=4, cue_channels=2, queue_length=2, model_dim=16, heads=2, ffn_hidden=16, dropout=0.0)
FAST = TrainConfig(steps=40, batch_size=4, lr=1e-2, eval_every=20, patience=10, target_scale=1.0)


def synthetic_sequence(name: str, frames: int, seed: int, grid=(4, 6), cell=4) -> TrainingSequence:
    """Random features; a 2x2-patch block with a strong cue is the moving object (the label)."""
    rng = np.random.default_rng(seed)
    h, w = grid
    features = rng.normal(size=(frames, h, w, 4)).astype(np.float32)
    cue = rng.normal(0, 0.2, size=(frames, h, w, 2)).astype(np.float32)
    masks = np.zeros((frames, h * cell, w * cell), bool)
    for t in range(frames):
        r, c = rng.integers(0, h - 1), rng.integers(0, w - 1)
        cue[t, r : r + 2, c : c + 2] += 4.0
        masks[t, r * cell : (r + 2) * cell, c * cell : (c + 2) * cell] = True
    return TrainingSequence(name, features, masks, cue)


def test_losses_match_hand_computation():
    prob = torch.tensor([[[0.2, 0.9], [0.5, 0.0]]])
    target = torch.tensor([[[0.0, 1.0], [1.0, 0.0]]])
    assert l1_loss(prob, target).item() == pytest.approx((0.2 + 0.1 + 0.5 + 0.0) / 4)
    logits = torch.tensor([[[0.0, 2.0], [-1.0, 3.0]]])
    p = 1 / (1 + np.exp(-np.array([0.0, 2.0, -1.0, 3.0])))
    t = np.array([0.0, 1.0, 1.0, 0.0])
    expected_bce = -np.mean(t * np.log(p) + (1 - t) * np.log(1 - p))
    assert bce_loss(logits, target).item() == pytest.approx(expected_bce, rel=1e-5)
    inter, total = 0.9 + 0.5, 0.2 + 0.9 + 0.5 + 2.0
    assert dice_loss(prob, target).item() == pytest.approx(1 - (2 * inter + 1) / (total + 1), rel=1e-6)
    # A perfect prediction has zero L1 and Dice loss; the weights scale the terms.
    assert dice_loss(target, target).item() == pytest.approx(0.0, abs=1e-7)
    parts = combined_loss(logits, target, TrainConfig(lambda_l1=2.0, lambda_bce=0.0, lambda_dice=0.5))
    assert parts["total"].item() == pytest.approx(2 * parts["l1"].item() + 0.5 * parts["dice"].item(), rel=1e-6)


def test_clips_zero_pad_the_sequence_start_and_use_the_stride():
    sequence = synthetic_sequence("s", frames=6, seed=0)
    assert queue_indices(5, 3, 2) == [0, 2, 4] and queue_indices(1, 3, 1) == [-2, -1, 0]
    clip = read_clip(sequence, t=1, queue_length=3, stride=1)  # queue frames -2, -1, 0
    assert clip["features"].shape == (4, 4, 6, 4)
    assert not clip["features"][:2].any() and not clip["cue"][:2].any()
    np.testing.assert_array_equal(clip["features"][2], sequence.features[0])
    np.testing.assert_array_equal(clip["features"][3], sequence.features[1])
    strided = read_clip(sequence, t=5, queue_length=2, stride=2)  # frames 2, 4, 5
    np.testing.assert_array_equal(strided["features"], sequence.features[[2, 4, 5]])
    np.testing.assert_array_equal(strided["mask"], sequence.masks[5])


def test_flip_negates_cue_x_and_keeps_padding_zero():
    sequence = synthetic_sequence("s", frames=3, seed=1)
    clip = read_clip(sequence, t=0, queue_length=2, stride=1)
    config = TrainConfig(flip_prob=1.0, feature_noise=0.0, feature_dropout=0.0, cue_noise=0.0)
    flipped = augment_clip(clip, np.random.default_rng(0), config)
    np.testing.assert_array_equal(flipped["mask"], sequence.masks[0][:, ::-1])
    np.testing.assert_allclose(flipped["cue"][-1, :, ::-1, 0], -sequence.cue[0, :, :, 0])
    np.testing.assert_allclose(flipped["cue"][-1, :, ::-1, 1], sequence.cue[0, :, :, 1])
    noisy = augment_clip(clip, np.random.default_rng(0), TrainConfig(feature_noise=0.5, cue_noise=0.5))
    assert not noisy["features"][:2].any() and not noisy["cue"][:2].any()


def test_crop_cuts_features_cue_and_masks_to_one_window():
    sequence = synthetic_sequence("s", frames=6, seed=2, grid=(8, 10), cell=4)
    clip = read_clip(sequence, t=4, queue_length=2, stride=1, steps=2)
    cropped = crop_clip(clip, 0.5, np.random.default_rng(3))
    assert cropped["features"].shape == (clip["features"].shape[0], 4, 5, 4)
    assert cropped["mask"].shape == cropped["previous_mask"].shape == (16, 20)
    # find the window in the features, then check the cue and both masks came from the same one
    full = clip["features"][-1]
    (top, left), = [(r, c) for r in range(5) for c in range(6) if np.array_equal(full[r : r + 4, c : c + 5], cropped["features"][-1])]
    share = np.hypot(16, 20) / np.hypot(32, 40)  # the window's share of the image diagonal
    np.testing.assert_allclose(cropped["cue"], clip["cue"][:, top : top + 4, left : left + 5] / share, rtol=1e-6)
    np.testing.assert_array_equal(cropped["mask"], clip["mask"][4 * top : 4 * top + 16, 4 * left : 4 * left + 20])
    np.testing.assert_array_equal(cropped["previous_mask"], clip["previous_mask"][4 * top : 4 * top + 16, 4 * left : 4 * left + 20])
    # a tiny fraction still leaves MIN_CROP_PATCHES per side; fraction 1 is the clip itself
    assert crop_clip(clip, 0.01, np.random.default_rng(0))["features"].shape[1:3] == (4, 4)
    whole = crop_clip(clip, 1.0, np.random.default_rng(0))
    np.testing.assert_array_equal(whole["features"], clip["features"])
    np.testing.assert_array_equal(whole["cue"], clip["cue"])


def test_cue_gain_scales_the_whole_clip_by_one_factor_in_its_bounds():
    sequence = synthetic_sequence("s", frames=6, seed=4)
    clip = read_clip(sequence, t=4, queue_length=2, stride=1)
    quiet = dict(flip_prob=0.0, feature_noise=0.0, feature_dropout=0.0, cue_noise=0.0)
    gains = []
    for seed in range(8):
        out = augment_clip(clip, np.random.default_rng(seed), TrainConfig(cue_gain_min=0.5, cue_gain_max=2.0, **quiet))
        ratio = out["cue"] / clip["cue"]
        np.testing.assert_allclose(ratio, ratio.flat[0], rtol=1e-5)  # one factor for every frame and channel
        gains.append(float(ratio.flat[0]))
    assert all(0.5 <= g <= 2.0 for g in gains) and max(gains) / min(gains) > 1.5
    fixed = augment_clip(clip, np.random.default_rng(0), TrainConfig(cue_gain_min=3.0, cue_gain_max=3.0, **quiet))
    np.testing.assert_allclose(fixed["cue"], 3 * clip["cue"], rtol=1e-6)  # equal bounds: that gain
    # ... and no draw: the cue noise drawn after the gain is the same as without a gain
    noisy = {gain: augment_clip(clip, np.random.default_rng(5), TrainConfig(cue_gain_min=gain, cue_gain_max=gain, flip_prob=0.0))
             for gain in (1.0, 2.0)}
    np.testing.assert_allclose(noisy[2.0]["cue"] - 2 * clip["cue"], noisy[1.0]["cue"] - clip["cue"], atol=1e-5)
    with pytest.raises(CatalogError, match="cue_gain_min"):
        TrainConfig(cue_gain_min=2.0, cue_gain_max=1.0)


def test_cropped_batches_share_a_grid_and_crop_off_draws_nothing():
    sequences = [synthetic_sequence("a", 8, 0, grid=(8, 10))]
    config = dataclasses.replace(TINY, mask_feedback=True)
    cropping = dataclasses.replace(FAST, crop_prob=1.0, crop_min_fraction=0.5)
    shapes = set()
    for step in range(6):
        batch = sample_batch(sequences, config, cropping, step)
        grid = tuple(batch["current"].shape[1:3])
        assert batch["queue"].shape[2:4] == grid and batch["prior"].shape[1:] == grid
        assert batch["target"].shape[1:] == (grid[0] * 4, grid[1] * 4)  # cell 4, target_scale 1
        shapes.add(grid)
    assert len(shapes) > 1 and all(4 <= h <= 8 and 5 <= w <= 10 for h, w in shapes)
    # crop_prob 0 (the default) draws nothing: any crop_prob > 0 draws, shifting every later choice of the step
    plain, drawn = (sample_batch(sequences, config, dataclasses.replace(FAST, crop_prob=p), 2) for p in (0.0, 1e-12))
    assert not torch.equal(plain["current"], drawn["current"])
    with pytest.raises(CatalogError, match="crop_prob"):
        TrainConfig(crop_prob=1.5)


def test_batches_are_deterministic_per_step():
    sequences = [synthetic_sequence("a", 8, 0), synthetic_sequence("b", 8, 1)]
    first, again, other = (sample_batch(sequences, TINY, FAST, step) for step in (3, 3, 4))
    for key in ("current", "queue", "target", "current_cue"):
        assert torch.equal(first[key], again[key])
    assert not torch.equal(first["current"], other["current"])
    assert first["queue"].shape == (4, 2, 4, 6, 4) and first["target"].shape == (4, 16, 24)


def test_mask_feedback_batches_carry_a_perturbed_previous_mask():
    sequence = synthetic_sequence("a", 8, 0)
    assert not read_clip(sequence, 0, 2, 1)["previous_mask"].any()
    np.testing.assert_array_equal(read_clip(sequence, 5, 2, 1)["previous_mask"], sequence.masks[4])
    config = dataclasses.replace(TINY, mask_feedback=True)
    batch, again = (sample_batch([sequence], config, FAST, 3) for _ in range(2))
    assert batch["prior"].shape == (4, 4, 6) and torch.equal(batch["prior"], again["prior"])
    assert 0 <= batch["prior"].min() and batch["prior"].max() <= 1
    assert sample_batch([sequence], TINY, FAST, 3)["prior"] is None
    # Without perturbation the prior is the previous mask's area fraction per patch (4x4-pixel patches here).
    exact = TrainConfig(prior_drop=0.0, prior_noise=0.0, prior_clutter=0.0)
    area = sequence.masks[4].reshape(4, 4, 6, 4).mean(axis=(1, 3))
    rng = np.random.default_rng(0)
    degraded = perturbed_prior(area, rng, exact)
    assert np.all(degraded <= area + 1e-6) and np.corrcoef(degraded.ravel(), area.ravel())[0, 1] > 0.99
    assert not perturbed_prior(area, rng, dataclasses.replace(exact, prior_drop=1.0)).any()
    cluttered = [perturbed_prior(area, np.random.default_rng(k), dataclasses.replace(exact, prior_clutter=1.0)) for k in range(5)]
    assert any(np.abs(c - area).max() > 0.4 for c in cluttered)


def test_feedback_clips_run_earlier_frames_through_the_model_first():
    assert clip_frames(5, 2, 1) == [3, 4, 5] and clip_frames(5, 2, 2, steps=2) == [1, 2, 3, 4, 5]
    sequence = synthetic_sequence("a", 8, 0)
    config = dataclasses.replace(TINY, mask_feedback=True)
    batch = sample_batch([sequence], config, dataclasses.replace(FAST, feedback_steps=3, max_stride=1), 5)
    assert len(batch["history"]) == 2 and batch["history"][0]["queue"].shape == batch["queue"].shape
    clip = read_clip(sequence, 6, 2, 1, steps=3)  # frames 2..6; previous_mask is frame 3 (before the first step, 4)
    np.testing.assert_array_equal(clip["frames"], [2, 3, 4, 5, 6])
    np.testing.assert_array_equal(clip["previous_mask"], sequence.masks[3])
    model = GMM(config)
    prior = fed_back_prior(model, batch)
    assert prior.shape == batch["prior"].shape and model.training
    # A clip whose earlier frames lie before the start keeps the zero prior until its first real frame.
    early = sample_batch([synthetic_sequence("b", 2, 1)], config, dataclasses.replace(FAST, feedback_steps=3), 0)
    assert not early["history"][0]["valid"].any() and not early["prior"].any()


def test_training_with_mask_feedback_learns_and_streams():
    config = dataclasses.replace(TINY, mask_feedback=True)
    train = [synthetic_sequence("a", 24, 0), synthetic_sequence("b", 24, 1)]
    val = [synthetic_sequence("v", 12, 2)]
    result = train_gmm(config, FAST, train, lambda m: evaluate_gmm(m, val, 0), {}, log=lambda _: None)
    assert result.checkpoint["config"]["mask_feedback"] is True
    assert result.checkpoint["metrics"]["J"] > 0.8


def train_tiny(steps: int, resume=None, keep=None):
    train = [synthetic_sequence("a", 24, 0), synthetic_sequence("b", 24, 1)]
    val = [synthetic_sequence("v", 12, 2)]
    return train_gmm(
        TINY, dataclasses.replace(FAST, steps=steps), train, lambda m: evaluate_gmm(m, val, 0),
        {"backbone": "test", "patch_size": 4}, resume=resume, on_checkpoint=keep, log=lambda _: None,
    )


def test_training_learns_the_cue_and_resumes_exactly(tmp_path):
    checkpoints = []
    full = train_tiny(40, keep=checkpoints.append)
    losses = [h["loss"] for h in full.history]
    assert losses[-1] < 0.3 * losses[0], losses
    assert full.checkpoint["metrics"]["J"] > 0.8
    # Resume from the step-20 checkpoint after a round trip through torch.save / weights_only load.
    path = tmp_path / "resume.pt"
    torch.save(checkpoints[0], path)
    resumed = train_tiny(40, resume=torch.load(path, weights_only=True))
    for key, value in full.checkpoint["state_dict"].items():
        assert torch.allclose(value, resumed.checkpoint["state_dict"][key], atol=1e-6), key
    with pytest.raises(CatalogError, match="other settings"):
        train_gmm(dataclasses.replace(TINY, model_dim=8), FAST, [synthetic_sequence("a", 8, 0)], lambda m: {"J": 0.0},
                  {}, resume=checkpoints[0])


def test_max_steps_stops_early_on_the_full_schedule():
    """max_steps = 20 of a 40-step schedule: the first 20 steps of the 40-step run exactly (same learning
    rates), validated at step 20, and not a 20-step run (whose cosine decay ends sooner)."""
    checkpoints = []
    train_tiny(40, keep=checkpoints.append)
    train = [synthetic_sequence("a", 24, 0), synthetic_sequence("b", 24, 1)]
    val = [synthetic_sequence("v", 12, 2)]
    capped = train_gmm(TINY, dataclasses.replace(FAST, steps=40, max_steps=20), train, lambda m: evaluate_gmm(m, val, 0),
                       {"backbone": "test", "patch_size": 4}, log=lambda _: None)
    assert [h["step"] for h in capped.history] == [20] and capped.checkpoint["step"] == 20
    for key, value in checkpoints[0]["last_state_dict"].items():
        assert torch.allclose(value, capped.checkpoint["state_dict"][key], atol=1e-6), key
    short = train_tiny(20)
    assert any(not torch.allclose(v, capped.checkpoint["state_dict"][k], atol=1e-6) for k, v in short.checkpoint["state_dict"].items())
    with pytest.raises(CatalogError, match="max_steps"):
        TrainConfig(max_steps=-1)


def test_checkpoint_round_trip_and_mismatch_refusal(tmp_path):
    result = train_tiny(20)
    checkpoint = result.checkpoint
    assert {"config", "backbone", "patch_size", "metrics", "state_dict", "train_config"} <= set(checkpoint)
    path = tmp_path / "gmm.pt"
    torch.save(checkpoint, path)
    loaded = torch.load(path, weights_only=True)
    model_a, model_b = load_gmm(checkpoint, "memory"), load_gmm(loaded, str(path))
    sequence = synthetic_sequence("t", 5, 3)
    outs = [
        [p.prob for p in predict_sequence(m, sequence.features, sequence.cue, (16, 24), 1)] for m in (model_a, model_b)
    ]
    np.testing.assert_array_equal(np.stack(outs[0]), np.stack(outs[1]))
    assert outs[0][0].shape == (16, 24) and outs[0][0].dtype == np.float32
    check_compatible(loaded, str(path), "test", 4, 4, cue_available=True)
    with pytest.raises(ModelMismatchError, match=r"gmm\.pt.*trained on 'test' features but the features are 'alike-n'"):
        check_compatible(loaded, str(path), "alike-n", 4, 4, cue_available=True)
    with pytest.raises(ModelMismatchError, match="needs the motion cue"):
        check_compatible(loaded, str(path), "test", 4, 4, cue_available=False)
    with pytest.raises(ModelMismatchError, match="feature channels"):
        check_compatible(loaded, str(path), "test", 128, 4, cue_available=True)
    with pytest.raises(GGDError, match="not a ggd-flow GMM checkpoint"):
        load_gmm({"state_dict": {}}, "bogus.pt")


def test_nothing_moving_gives_empty_masks():
    """With a cue-driven model and no cue anywhere, the probability map is flat: no mask is invented."""
    result = train_tiny(40)
    model = load_gmm(result.checkpoint, "memory")
    sequence = synthetic_sequence("still", 4, 5)
    still_cue = np.zeros_like(sequence.cue)
    masks = [p.mask for p in predict_sequence(model, sequence.features, still_cue, (16, 24), 1)]
    moving = [p.mask for p in predict_sequence(model, sequence.features, sequence.cue, (16, 24), 1)]
    assert not any(m.any() for m in masks)
    assert all(m.any() for m in moving)


SPLIT = {"train_sequences": ["a"], "val_sequences": ["b"]}


def test_gmm_block_is_sorted_into_its_sections():
    params = GMMTrainingParams.from_params({**SPLIT, "use_cue": False, "queue_length": 4, "lr": 0.1, "refine": True,
                                            "refiner": {"width": 12, "dilations": [1, 3]}, "refiner_training": {"steps": 5}})
    config = params.model_config(128)
    assert config.cue_channels == 0 and config.queue_length == 4 and config.feature_dim == 128
    assert params.training == TrainConfig(lr=0.1) and params.train_sequences == ("a",)
    assert params.refiner.width == 12 and params.refiner.dilations == (1, 3) and params.refiner_training.steps == 5
    assert params.datasets == ("features", "flow", "gt_masks", "frames") and not params.uses_dense_flow
    defaults = GMMTrainingParams.from_params(SPLIT)  # defaults live in the dataclasses, not in the stage
    assert defaults.use_cue and defaults.val_dilation_radius == 1 and defaults.model_config(4) == GMMConfig(feature_dim=4)


def test_gmm_block_names_unknown_and_bad_keys():
    with pytest.raises(CatalogError, match=r"unknown key\(s\) \['bogus'\] in params.gmm"):
        GMMTrainingParams.from_params({**SPLIT, "bogus": 1})
    with pytest.raises(CatalogError, match=r"unknown key\(s\) \['widht'\] in params.gmm.refiner"):
        GMMTrainingParams.from_params({**SPLIT, "refiner": {"widht": 8}})
    with pytest.raises(CatalogError, match=r"unknown key\(s\) \['model'\]"):
        GMMTrainingParams.from_params({**SPLIT, "model": {}})
    with pytest.raises(CatalogError, match="gmm parameters"):
        GMMTrainingParams.from_params({**SPLIT, "model_dim": 10, "heads": 4}).model_config(128)
    with pytest.raises(CatalogError, match="gmm parameters"):
        GMMTrainingParams.from_params({"train_sequences": ["a"]})
    with pytest.raises(CatalogError, match="gmm.lr is 'fast'"):
        GMMTrainingParams.from_params({**SPLIT, "lr": "fast"})
    with pytest.raises(CatalogError, match="gmm.use_cue"):
        GMMTrainingParams.from_params({**SPLIT, "use_cue": "yes"})
    with pytest.raises(CatalogError, match="gmm.steps"):
        TrainConfig(steps=0)


@pytest.mark.parametrize("extra", [[], ["davis.yaml"], ["ci.yaml"], ["davis.yaml", "more_toy.yaml"], ["davis.yaml", "toy_wide.yaml"],
                                   ["davis.yaml", "toy_articulated.yaml"]])
def test_every_catalog_gmm_block_parses(extra):
    from ggd_flow.engine.catalog import load_catalog

    catalog = load_catalog([ROOT / "catalog.yaml"] + [ROOT / "catalogs" / name for name in extra])
    params = GMMTrainingParams.from_params(catalog.params_for(None)["gmm"])
    check_split(params.train_sequences, params.val_sequences, catalog.sequences)
    assert params.refine and params.training.grad_clip == 1.0 and params.refiner_training.grad_clip == 0.0


def test_split_and_feature_checks_name_the_problem():
    assert check_split(("a",), ["b"], ["a", "b", "c"]) == (["a"], ["b"])
    with pytest.raises(CatalogError, match=r"name \['x'\], which are not in the catalog"):
        check_split(["a"], ["x"], ["a", "b"])
    with pytest.raises(CatalogError, match=r"disjoint \(shared: \['a'\]\)"):
        check_split(["a"], ["a", "b"], ["a", "b"])
    attrs = {"a": {"backbone": "alike-n", "patch_size": 14}, "b": {"backbone": "alike-n", "patch_size": 14}}
    assert check_feature_attributes(attrs, "alike-n") == ("alike-n", 14)
    with pytest.raises(GGDError, match="features of 'b' are alike-n/16 px but those of 'a' are alike-n/14 px"):
        check_feature_attributes({**attrs, "b": {"backbone": "alike-n", "patch_size": 16}}, "alike-n")
    with pytest.raises(GGDError, match="the catalog asks for 'dinov2_vits14'"):
        check_feature_attributes(attrs, "dinov2_vits14")


def test_load_training_sequence_reads_what_is_used_and_checks_shapes():
    source = synthetic_sequence("s", 3, 0)
    flow = {"cue": source.cue, "residual": np.zeros((3, 16, 24, 2), np.float16), "flow": np.ones((3, 16, 24, 2), np.float16)}
    frames = np.zeros((3, 16, 24, 3), np.uint8)
    plain = load_training_sequence("s", source.features, source.masks, flow, synthetic=True, use_cue=False)
    assert plain.cue is None and plain.frames is None and plain.residual is None and plain.flow is None and plain.synthetic
    full = load_training_sequence("s", source.features, source.masks, flow, frames, synthetic=False, use_cue=True,
                                  dense_flow=True)
    assert full.cue.dtype == np.float32 and full.frames.shape == frames.shape and full.flow.dtype == np.float16
    with pytest.raises(GGDError, match="sequence 's': features .* disagree on frames, size or patch grid"):
        load_training_sequence("s", source.features, source.masks, flow, frames[:, :8], synthetic=False, use_cue=True)


def test_fit_keeps_a_resume_file_and_ignores_one_of_other_settings(tmp_path):
    train = [synthetic_sequence("a", 24, 0), synthetic_sequence("b", 24, 1)]
    val = [synthetic_sequence("v", 12, 2)]
    block = {"train_sequences": ["a", "b"], "val_sequences": ["v"], **{k: getattr(TINY, k) for k in
             ("queue_length", "model_dim", "heads", "ffn_hidden", "dropout")}, "steps": 20, "batch_size": 4, "lr": 1e-2,
             "eval_every": 10, "patience": 10, "target_scale": 1.0, "val_dilation_radius": 0}
    params = GMMTrainingParams.from_params(block)
    resume = ResumeFile.next_to(tmp_path / "models" / "gmm.pt")
    flow_attrs = {"preset": "medium", "ego_motion": "homography"}
    checkpoint, summary = fit_motion_model(params, train, val, "test", 4, flow_attrs, resume, log=lambda _: None)
    assert resume.path == tmp_path / "models" / "gmm.resume.pt" and resume.load()["step"] == 20
    assert checkpoint["flow"]["preset"] == "medium" and checkpoint["flow"]["dis_patch_size"] is None
    assert checkpoint["split"] == {"train": ["a", "b"], "val": ["v"]} and summary["steps"] == 20
    lines: list[str] = []
    again, _ = fit_motion_model(params, train, val, "test", 4, flow_attrs, resume, log=lines.append)
    assert any("resuming from" in line and "at step 20" in line for line in lines)
    for key, value in checkpoint["state_dict"].items():
        assert torch.equal(value, again["state_dict"][key]), key
    lines.clear()
    other = GMMTrainingParams.from_params({**block, "lr": 5e-3})
    fit_motion_model(other, train, val, "test", 4, flow_attrs, resume, log=lines.append)
    assert any("ignoring" in line and "other settings" in line for line in lines)
    resume.discard()
    assert resume.load() is None


def test_early_stopping_keeps_the_best_of_its_metric():
    scores = iter([{"J": 0.5, "JF": 0.4}, {"J": 0.6, "JF": 0.3}, {"J": 0.4, "JF": 0.45}])
    model = torch.nn.Linear(1, 1)
    by_jf, by_j = EarlyStopping(metric="JF"), EarlyStopping()
    for step, metrics in enumerate(scores, start=1):
        by_jf.step = by_j.step = step
        by_jf.evaluate(model, lambda _: metrics, 0.0)
        by_j.evaluate(model, lambda _: metrics, 0.0)
    assert (by_jf.best["step"], by_jf.best["score"], by_jf.stale) == (3, 0.45, 0)
    assert (by_j.best["step"], by_j.best["score"], by_j.stale) == (2, 0.6, 1)
    with pytest.raises(KeyError, match=r"early stopping on 'JF', but validation returned only \['J'\]"):
        EarlyStopping(metric="JF").evaluate(model, lambda _: {"J": 0.5}, 0.0)


def test_paste_fraction_draws_composites_at_that_share_and_changes_nothing_without_them():
    real = [dataclasses.replace(synthetic_sequence(f"real{i}", 10, i), synthetic=False) for i in range(2)]
    pasted = [dataclasses.replace(synthetic_sequence(f"paste{i}", 10, 10 + i), synthetic=False, pasted=True) for i in range(6)]
    toy = [dataclasses.replace(synthetic_sequence("toy", 10, 20), synthetic=True)]
    mixed = real + pasted + toy

    def share(fraction: float, sequences=mixed, draws: int = 4000) -> float:
        rng = np.random.default_rng(0)
        names = [draw_sequence(sequences, 0.4, rng, fraction).name for _ in range(draws)]
        real_draws = [n for n in names if n != "toy"]
        assert abs(len(real_draws) / draws - 0.6) < 0.03  # the toy share is untouched
        return sum(n.startswith("paste") for n in real_draws) / len(real_draws)

    assert abs(share(-1.0) - 0.75) < 0.03  # by length: 6 of 8 equal-length real sequences
    assert abs(share(1 / 3) - 1 / 3) < 0.03 and share(0.0) == 0.0 and share(1.0) == 1.0
    # Without composites the fraction draws nothing: the stream is that of a run without the option.
    plain = real + toy

    def stream(*fraction: float) -> list[str]:
        rng = np.random.default_rng(5)
        return [draw_sequence(plain, 0.4, rng, *fraction).name for _ in range(50)]

    assert stream(-1.0) == stream(0.5) == stream() and len(set(stream())) == 3
    with pytest.raises(CatalogError, match="gmm.paste_fraction is 1.5"):
        TrainConfig(paste_fraction=1.5)
