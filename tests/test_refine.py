"""Pixel refiner: identity at start, input checks, gradcheck, warping, crops, unrolled training,
causal inference with its memory input, loading."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from ggd_flow.errors import CatalogError
from ggd_flow.motion.flow import cue_scale
from ggd_flow.motion.gmm import GMM, GMMConfig
from ggd_flow.motion.infer import ModelMismatchError, evaluate_gmm, load_refiner, predict_sequence
from ggd_flow.motion.cue_encoding import REFINER_FRAME_FLOOR
from ggd_flow.motion.refine import MaskRefiner, RefinerConfig, encode_residual, pixel_inputs, warp_previous
from ggd_flow.motion.refine_train import sample_crops, sequence_logits, train_refiner, unrolled_logits
from ggd_flow.motion.training_config import RefinerTrainConfig, TrainConfig
from ggd_flow.motion.training_data import TrainingSequence

MEMORY = RefinerConfig(use_previous=True)  # the default refiner plus its memory input

TINY_GMM = GMMConfig(feature_dim=4, cue_channels=2, queue_length=2, model_dim=8, heads=2, ffn_hidden=8, dropout=0.0)


def pixel_sequence(name: str, frames: int, seed: int, grid=(4, 6), cell=8) -> TrainingSequence:
    """A bright rectangle at pixel offsets the patch grid cannot follow, moving against a still
    background: its residual is 3 px, the background's 0. Features and cue carry nothing."""
    rng = np.random.default_rng(seed)
    h, w = grid[0] * cell, grid[1] * cell
    rgb = np.full((frames, h, w, 3), 60, np.uint8)
    residual = np.zeros((frames, h, w, 2), np.float16)
    masks = np.zeros((frames, h, w), bool)
    for t in range(frames):
        top, left = rng.integers(0, h - 12), rng.integers(0, w - 14)
        height, width = rng.integers(5, 12), rng.integers(6, 14)
        masks[t, top : top + height, left : left + width] = True
    rgb[masks] = 200
    residual[masks] = 3.0
    features = rng.normal(size=(frames, *grid, 4)).astype(np.float32)
    cue = np.zeros((frames, *grid, 2), np.float32)
    flow = rng.normal(0, 0.5, (frames, h, w, 2)).astype(np.float16)
    return TrainingSequence(name, features, masks, cue, frames=rgb, residual=residual, flow=flow)


def refiner_inputs(batch: int, hw=(20, 30)) -> tuple[torch.Tensor, ...]:
    """Random logits, residual, RGB and memory inputs of a refiner with memory."""
    return (torch.randn(batch, 1, *hw), torch.randn(batch, 2, *hw), torch.rand(batch, 3, *hw), torch.rand(batch, 1, *hw))


def test_untrained_refiner_is_the_identity():
    refiner = MaskRefiner(MEMORY)
    inputs = refiner_inputs(2)
    out = refiner(*inputs)
    assert out.shape == (2, 1, 20, 30) and out.dtype == torch.float32
    assert torch.equal(out, inputs[0])


def test_wrong_inputs_are_refused_by_name():
    refiner = MaskRefiner(MEMORY)
    logits, memory = torch.zeros(1, 1, 8, 8), torch.zeros(1, 1, 8, 8)
    with pytest.raises(ValueError, match="needs residual"):
        refiner(logits, None, torch.zeros(1, 3, 8, 8), memory)
    with pytest.raises(ValueError, match=r"rgb must be \[1, 3, 8, 8\]"):
        refiner(logits, torch.zeros(1, 2, 8, 8), torch.zeros(1, 3, 8, 9), memory)
    with pytest.raises(ValueError, match="needs previous"):
        refiner(logits, torch.zeros(1, 2, 8, 8), torch.zeros(1, 3, 8, 8))
    no_rgb = MaskRefiner(RefinerConfig(use_rgb=False, use_previous=False))
    with pytest.raises(ValueError, match="takes no rgb"):
        no_rgb(logits, torch.zeros(1, 2, 8, 8), torch.zeros(1, 3, 8, 8))
    with pytest.raises(ValueError, match="takes no previous"):
        no_rgb(logits, torch.zeros(1, 2, 8, 8), None, memory)
    with pytest.raises(AssertionError, match=r"logits must be \[B, 1, H, W\]"):
        refiner(torch.zeros(1, 8, 8), torch.zeros(1, 2, 8, 8), torch.zeros(1, 3, 8, 8), memory)
    with pytest.raises(ValueError, match="dilations"):
        RefinerConfig(dilations=())
    with pytest.raises(ValueError, match="unknown key"):
        RefinerConfig.from_dict({"widht": 8})
    with pytest.raises(CatalogError, match="refiner_training.lr"):
        RefinerTrainConfig(lr="fast")
    with pytest.raises(CatalogError, match=r"unknown key\(s\) \['step'\] in params.gmm.refiner_training"):
        RefinerTrainConfig.from_dict({"step": 3})
    with pytest.raises(CatalogError, match=r"refiner_training.select_on is 'F'; use one of \['J', 'JF'\]"):
        RefinerTrainConfig(select_on="F")


def test_residual_encoding_is_the_documented_formula():
    """[sign(r) log(1 + |r|), |r| / (mean_frame |r| + floor)]: the refiner's own constants (see cue_encoding)."""
    residual = torch.randn(2, 2, 5, 6, dtype=torch.float64) * 2
    magnitude = torch.sqrt((residual**2).sum(dim=1, keepdim=True))
    expected = torch.cat([torch.sign(residual) * torch.log(1 + residual.abs()),
                          magnitude / (magnitude.mean(dim=(2, 3), keepdim=True) + REFINER_FRAME_FLOOR)], dim=1)
    assert torch.allclose(encode_residual(residual), expected, atol=1e-12)


def test_gradcheck_through_every_input():
    torch.manual_seed(0)
    refiner = MaskRefiner(RefinerConfig(width=2, dilations=(1, 2), use_previous=True)).double()
    torch.nn.init.normal_(refiner.out.weight)  # away from the zero start, so every path carries gradient
    logits = torch.randn(1, 1, 6, 7, dtype=torch.float64, requires_grad=True)
    residual = (torch.randn(1, 2, 6, 7, dtype=torch.float64) + 0.5).requires_grad_()  # away from sign()'s kink
    rgb = torch.rand(1, 3, 6, 7, dtype=torch.float64, requires_grad=True)
    previous = torch.rand(1, 1, 6, 7, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(refiner, (logits, residual, rgb, previous))


def test_forward_is_the_plain_layer_definition():
    """The channels-last, in-place forward equals the layers applied one by one on NCHW tensors."""
    torch.manual_seed(1)
    refiner = MaskRefiner(RefinerConfig()).eval()
    torch.nn.init.normal_(refiner.out.weight)
    logits, residual, rgb = torch.randn(2, 1, 20, 23), torch.randn(2, 2, 20, 23) * 3, torch.rand(2, 3, 20, 23)
    x = refiner.inputs(logits, residual, rgb)
    hidden = torch.relu(torch.nn.functional.conv2d(x, refiner.inp.weight, refiner.inp.bias, padding=1))
    for block, dilation in zip(refiner.blocks, refiner.config.dilations):
        hidden = hidden + torch.relu(torch.nn.functional.conv2d(hidden, block.weight, block.bias, padding=dilation,
                                                                dilation=dilation))
    expected = logits + torch.nn.functional.conv2d(hidden, refiner.out.weight, refiner.out.bias)
    with torch.no_grad():
        out = refiner(logits, residual, rgb)
    assert out.shape == (2, 1, 20, 23) and out.dtype == torch.float32
    assert torch.allclose(out, expected, atol=1e-5)


def test_warp_moves_the_previous_map_with_the_flow():
    previous = torch.zeros(1, 1, 12, 16)
    previous[0, 0, 4:7, 5:9] = 1.0
    assert torch.equal(warp_previous(previous, torch.zeros(1, 2, 12, 16)), previous)
    shift = torch.zeros(1, 2, 12, 16)
    shift[:, 0], shift[:, 1] = 3.0, -2.0  # content moves 3 px right and 2 px up from t-1 to t
    moved = warp_previous(previous, shift)
    expected = torch.zeros_like(previous)
    expected[0, 0, 2:5, 8:12] = 1.0
    assert torch.allclose(moved, expected, atol=1e-6)
    half = warp_previous(previous, shift * 0.5)  # sub-pixel: bilinear, mass kept inside the frame
    assert half.sum().item() == pytest.approx(previous.sum().item(), rel=1e-5)
    border = warp_previous(torch.arange(16.0).expand(1, 1, 12, 16).contiguous(), torch.full((1, 2, 12, 16), -5.0))
    assert torch.allclose(border[0, 0, :, -1], torch.full((12,), 15.0))  # beyond the edge: the border value
    batch = warp_previous(previous.expand(2, 1, 12, 16), torch.cat([torch.zeros_like(shift), shift]))
    assert torch.equal(batch[0], previous[0]) and torch.allclose(batch[1], expected[0], atol=1e-6)
    with pytest.raises(AssertionError, match=r"flow must be \[B, 2, H, W\]"):
        warp_previous(previous, torch.zeros(1, 2, 12, 15))
    with pytest.raises(AssertionError, match=r"previous must be \[B, 1, H, W\]"):
        warp_previous(previous[0], shift)


def test_pixel_inputs_units_and_layout():
    frames = np.full((2, 10, 12, 3), 255, np.uint8)
    residual = np.ones((2, 10, 12, 2), np.float16)
    flow = np.full((2, 10, 12, 2), 2.5, np.float16)
    residual_t, rgb_t, flow_t = pixel_inputs(MEMORY, frames, residual, flow)
    assert residual_t.shape == (2, 2, 10, 12) and rgb_t.shape == (2, 3, 10, 12) and flow_t.shape == (2, 2, 10, 12)
    assert torch.allclose(residual_t, torch.full_like(residual_t, 1.0 / cue_scale((10, 12))))
    assert torch.equal(rgb_t, torch.ones_like(rgb_t)) and torch.equal(flow_t, torch.full_like(flow_t, 2.5))
    assert flow_t.dtype == residual_t.dtype == rgb_t.dtype == torch.float32
    assert pixel_inputs(RefinerConfig(use_rgb=False, use_previous=False), None, residual).rgb is None
    with pytest.raises(ValueError, match="RGB frames"):
        pixel_inputs(MEMORY, None, residual, flow)
    with pytest.raises(ValueError, match="dense flow"):
        pixel_inputs(MEMORY, frames, residual)


def test_crops_are_deterministic_and_flips_negate_the_residual_and_flow_x():
    sequence = pixel_sequence("a", 6, 0)
    logits = {"a": np.random.default_rng(0).normal(size=(6, 4, 6)).astype(np.float32)}
    plain = RefinerTrainConfig(batch_size=3, crop=16, flip_prob=0.0, unroll=3)
    flipped = dataclasses.replace(plain, flip_prob=1.0)
    a = sample_crops([sequence], logits, MEMORY, plain, step=5)
    b = sample_crops([sequence], logits, MEMORY, plain, step=5)
    c = sample_crops([sequence], logits, MEMORY, flipped, step=5)
    assert a["logits"].shape == (3, 3, 1, 16, 16) and a["target"].shape == (3, 16, 16)
    assert a["rgb"].shape == (3, 3, 3, 16, 16) and a["flow"].shape == a["residual"].shape == (3, 3, 2, 16, 16)
    assert a["initial"].shape == (3, 1, 16, 16) and a["first"].shape == (3, 3) and a["first"].dtype == torch.bool
    for key in ("logits", "residual", "rgb", "flow", "first", "initial", "target"):
        assert torch.equal(a[key], b[key]), key
    # The flip draw comes after the crop draws of each sample, so the windows are the same.
    assert torch.equal(c["target"], a["target"].flip(-1)) and torch.equal(c["initial"], a["initial"].flip(-1))
    for key in ("residual", "flow"):
        assert torch.equal(c[key][:, :, 0], -a[key][:, :, 0].flip(-1)), key
        assert torch.equal(c[key][:, :, 1], a[key][:, :, 1].flip(-1)), key
    # Logit noise and scaling change only the GMM logits (and the GMM's probability the memory starts from).
    noisy = dataclasses.replace(plain, logit_noise=1.0, logit_scale=0.5)
    d, e = (sample_crops([sequence], logits, MEMORY, noisy, step=5) for _ in range(2))
    assert torch.equal(d["logits"], e["logits"]) and not torch.allclose(d["logits"], a["logits"])
    for key in ("residual", "rgb", "flow", "first", "target"):
        assert torch.equal(d[key], a[key]), key
    # Without the memory input a crop is one frame, and the flow is not read.
    single = sample_crops([sequence], logits, RefinerConfig(use_previous=False), plain, step=5)
    assert single["logits"].shape == (3, 1, 1, 16, 16) and single["flow"] is None


def test_crops_follow_the_frames_in_order_and_stop_at_frame_0():
    sequence = pixel_sequence("a", 6, 0)
    logits = {"a": np.random.default_rng(0).normal(size=(6, 4, 6)).astype(np.float32)}
    config = RefinerTrainConfig(batch_size=40, crop=48, flip_prob=0.0, unroll=3)
    batch = sample_crops([sequence], logits, MEMORY, config, step=1)
    frames = torch.from_numpy(sequence.frames).permute(0, 3, 1, 2).float() / 255.0  # whole frames: crop = frame
    for i in range(config.batch_size):
        t = int(np.flatnonzero([torch.equal(batch["target"][i], torch.from_numpy(m.astype(np.float32))) for m in sequence.masks])[0])
        times = [t - 2, t - 1, t]
        assert batch["first"][i].tolist() == [u <= 0 for u in times]
        for k, u in enumerate(times):
            assert torch.equal(batch["rgb"][i, k], frames[max(u, 0)])
        if t - 3 < 0:
            assert not batch["initial"][i].any()  # the memory starts empty at the sequence start
        else:
            assert batch["initial"][i].min() > 0  # the GMM's probability of frame t - 3
    assert batch["first"][:, -1].any() and not batch["first"][:, -1].all()  # both cases were drawn


def test_unrolled_training_feeds_the_refiner_its_own_outputs():
    torch.manual_seed(0)
    refiner = MaskRefiner(RefinerConfig(width=4, dilations=(1,), use_previous=True))
    torch.nn.init.normal_(refiner.out.weight)
    sequence = pixel_sequence("a", 6, 0)
    logits = {"a": np.random.default_rng(0).normal(size=(6, 4, 6)).astype(np.float32)}
    batch = sample_crops([sequence], logits, refiner.config, RefinerTrainConfig(batch_size=2, crop=16, unroll=3), step=2)
    out = unrolled_logits(refiner, batch)
    assert out.shape == (2, 16, 16) and out.requires_grad

    previous = batch["initial"]  # the same recurrence written out frame by frame
    for k in range(3):
        memory = warp_previous(previous, batch["flow"][:, k]) * (~batch["first"][:, k]).float().view(-1, 1, 1, 1)
        refined = refiner(batch["logits"][:, k], batch["residual"][:, k], batch["rgb"][:, k], memory)
        previous = torch.sigmoid(refined)
    assert torch.allclose(out, refined[:, 0], atol=1e-6)
    out.sum().backward()
    assert refiner.out.weight.grad is not None and refiner.out.weight.grad.abs().sum() > 0


def trained_refiner(steps: int = 150, memory: bool = False, eval_every: int = 50, select_on: str = "JF"):
    torch.manual_seed(0)
    gmm = GMM(TINY_GMM).eval()
    train = [pixel_sequence("a", 24, 0), pixel_sequence("b", 24, 1)]
    val = [pixel_sequence("v", 10, 2)]
    config = RefinerTrainConfig(steps=steps, batch_size=4, crop=24, lr=1e-2, eval_every=eval_every, patience=10,
                                select_on=select_on)
    entry = train_refiner(gmm, RefinerConfig(width=8, dilations=(1, 2), use_previous=memory), config, TrainConfig(), train,
                          lambda refiner: evaluate_gmm(gmm, val, 0, refiner), log=lambda _: None)
    return gmm, val, entry


def test_training_learns_pixel_boundaries_the_patch_grid_cannot_draw():
    gmm, val, entry = trained_refiner()
    assert entry["history"][0]["step"] == 0  # the GMM alone
    alone = entry["history"][0]["val_J"]
    assert alone < 0.5 and entry["metrics"]["J"] > 0.8 and entry["best_step"] > 0
    assert set(entry) == {"config", "train_config", "state_dict", "metrics", "step", "best_step", "history"}
    refiner = load_refiner({"refiner": entry}, "test")
    scores = evaluate_gmm(gmm, val, 0, refiner)
    assert scores["J"] == pytest.approx(entry["metrics"]["J"])
    assert 0 < scores["F"] <= 1 and scores["JF"] == pytest.approx((scores["J"] + scores["F"]) / 2)
    assert {"val_J", "val_F", "val_JF"} <= set(entry["history"][-1])


def test_selection_on_jf_keeps_the_best_mean_of_j_and_f():
    """The refiner kept is the one of the pass with the best ``select_on`` score, which J alone may rank lower."""
    _, _, entry = trained_refiner(steps=60, eval_every=20, select_on="JF")
    best = max(entry["history"], key=lambda h: h["val_JF"])
    assert entry["train_config"]["select_on"] == "JF"
    assert entry["best_step"] == best["step"] and entry["metrics"]["JF"] == pytest.approx(best["val_JF"])


def test_sequence_logits_are_the_causal_stream():
    gmm = GMM(TINY_GMM).eval()
    sequence = pixel_sequence("a", 5, 0)
    logits = sequence_logits(gmm, sequence)
    assert logits.shape == (5, 4, 6) and logits.dtype == np.float32
    with torch.no_grad():
        first = gmm(torch.from_numpy(sequence.features[:1]), torch.zeros(1, 2, 4, 6, 4),
                    torch.from_numpy(sequence.cue[:1]), torch.zeros(1, 2, 4, 6, 2))
    assert np.allclose(logits[0], first[0].numpy(), atol=1e-5)


def test_refined_prediction_is_causal_and_needs_its_inputs():
    gmm, val, entry = trained_refiner(steps=50, memory=True)
    refiner = load_refiner({"refiner": entry}, "test")
    sequence = val[0]

    def predict(frames: np.ndarray, residual: np.ndarray, flow: np.ndarray) -> list[np.ndarray]:
        out = predict_sequence(gmm, iter(sequence.features), iter(sequence.cue), sequence.masks.shape[1:], 0,
                               refiner, iter(frames), iter(residual), iter(flow))
        return [p.prob for p in out]

    base = predict(sequence.frames, sequence.residual, sequence.flow)
    changed_frames, changed_residual, changed_flow = sequence.frames.copy(), sequence.residual.copy(), sequence.flow.copy()
    changed_frames[6:], changed_residual[6:], changed_flow[6:] = 255, 9.0, 4.0
    changed = predict(changed_frames, changed_residual, changed_flow)
    for t in range(6):
        assert np.array_equal(base[t], changed[t]), t
    assert not np.array_equal(base[6], changed[6])
    # The memory input carries frame 6's change forward even when only its flow differs.
    flow_only = sequence.flow.copy()
    flow_only[6] = 4.0
    later = predict(sequence.frames, sequence.residual, flow_only)
    assert np.array_equal(base[5], later[5]) and not np.array_equal(base[7], later[7])
    with pytest.raises(ValueError, match="needs the frames, residuals, flows"):
        next(predict_sequence(gmm, iter(sequence.features), iter(sequence.cue), sequence.masks.shape[1:], 0, refiner))


def test_load_refiner_absent_or_broken():
    assert load_refiner({"format": "x"}, "m.pt") is None
    # A refiner saved before the memory input existed (no use_previous in its config) loads without it.
    old = RefinerConfig(use_previous=False).to_dict()
    del old["use_previous"]
    loaded = load_refiner({"refiner": {"config": old, "state_dict": MaskRefiner(RefinerConfig(use_previous=False)).state_dict()}}, "m.pt")
    assert loaded is not None and not loaded.config.use_previous
    entry = {"config": RefinerConfig(width=4).to_dict(), "state_dict": MaskRefiner(RefinerConfig(width=8)).state_dict()}
    with pytest.raises(ModelMismatchError, match="m.pt: unreadable pixel refiner"):
        load_refiner({"refiner": entry}, "m.pt")
