"""GMM model: the paper's equations against independent formulas, shapes, input checks, gradients,
streaming == reference, causality."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from ggd_flow.errors import InputDataError
from ggd_flow.motion.clips import queue_indices
from ggd_flow.motion.cue_encoding import GMM_FRAME_FLOOR
from ggd_flow.motion.gmm import GMM, GMMConfig, GMMStream, cross_attention, enhance, sine_positions

TINY = GMMConfig(feature_dim=6, cue_channels=2, queue_length=3, model_dim=8, heads=2, ffn_hidden=8, dropout=0.0)
GRID = (3, 4)


def reference_logits(model: GMM, features: torch.Tensor, cues: torch.Tensor | None) -> torch.Tensor:
    """Frame-by-frame reference: build each frame's zero-padded queue and call ``forward``.

    features: [N, H', W', C], cues: [N, H', W', K] -> logits [N, H', W'].
    """
    c = model.config
    pad = c.queue_stride * c.queue_length  # zero frames in front of frame 0
    padded = torch.cat([features.new_zeros((pad,) + features.shape[1:]), features])
    padded_cues = None if cues is None else torch.cat([cues.new_zeros((pad,) + cues.shape[1:]), cues])
    out = []
    for t in range(features.shape[0]):
        rows = [pad + i for i in queue_indices(t, c.queue_length, c.queue_stride)]
        queue = padded[rows][None]  # [1, L, H', W', C]
        queue_cue = None if cues is None else padded_cues[rows][None]
        prior = None
        if c.mask_feedback:  # the model's own probability of the previous frame, zeros before frame 0
            prior = torch.sigmoid(out[-1])[None] if out else features.new_zeros((1,) + features.shape[1:3])
        out.append(model(features[t : t + 1], queue, None if cues is None else cues[t : t + 1], queue_cue, prior)[0])
    return torch.stack(out)


def stream_logits(model: GMM, features: torch.Tensor, cues: torch.Tensor | None) -> torch.Tensor:
    stream = GMMStream(model, tuple(features.shape[1:3]))
    return torch.stack([stream.step(features[t], None if cues is None else cues[t]) for t in range(features.shape[0])])


def random_inputs(config: GMMConfig, frames: int, seed: int = 0, dtype=torch.float32, grid=GRID):
    generator = torch.Generator().manual_seed(seed)
    features = torch.randn((frames,) + grid + (config.feature_dim,), generator=generator, dtype=dtype)
    cues = torch.randn((frames,) + grid + (config.cue_channels,), generator=generator, dtype=dtype) * 3 if config.cue_channels else None
    return features, cues


def randomised(model: GMM) -> GMM:
    """Give the zero-initialised slot encodings and alpha non-trivial values so the tests see them."""
    with torch.no_grad():
        for name in ("slot_keys", "slot_values"):
            getattr(model, name).normal_()
    return model.eval()


def test_cross_attention_is_per_head_softmax_attention():
    """Against the attention written out: per head, softmax(Q K^T / sqrt(d)) V with an explicit exp."""
    generator = torch.Generator().manual_seed(0)
    heads, dim = 2, 6
    queries, keys, values = (torch.randn(shape, generator=generator, dtype=torch.float64)
                             for shape in ((3, 5, dim), (3, 7, dim), (3, 7, dim)))
    split = dim // heads
    expected = torch.zeros_like(queries)
    for b in range(3):
        for h in range(heads):
            channels = slice(h * split, (h + 1) * split)
            q, k, v = queries[b, :, channels], keys[b, :, channels], values[b, :, channels]
            scores = torch.exp(q @ k.T / split**0.5)  # [5, 7]
            expected[b, :, channels] = (scores / scores.sum(dim=1, keepdim=True)) @ v
    assert torch.allclose(cross_attention(queries, keys, values, heads), expected, atol=1e-12)
    # One queued position: the softmax is 1, the output is its value for every query.
    single = cross_attention(queries, keys[:, :1], values[:, :1], heads)
    assert torch.allclose(single, values[:, :1].expand_as(queries), atol=1e-12)


def test_enhance_is_the_papers_modulation():
    generator = torch.Generator().manual_seed(1)
    attended = torch.randn(2, 3, 4, 8, generator=generator, dtype=torch.float64)
    alpha = 0.37
    ones, zeros = torch.ones_like(attended), torch.zeros_like(attended)
    assert torch.allclose(enhance(attended, ones, zeros, alpha), (1 + alpha) * attended, atol=1e-15)
    assert torch.allclose(enhance(attended, zeros, ones, alpha), (1 - alpha) * attended, atol=1e-15)
    assert torch.equal(enhance(attended, zeros, zeros, alpha), attended)
    dynamic, static = (torch.rand(attended.shape, generator=generator, dtype=torch.float64) for _ in range(2))
    numbers = zip(attended.flatten().tolist(), dynamic.flatten().tolist(), static.flatten().tolist())
    expected = torch.tensor([f * (1 + alpha * d) * (1 - alpha * s) for f, d, s in numbers], dtype=torch.float64)
    assert torch.allclose(enhance(attended, dynamic, static, alpha).flatten(), expected, atol=1e-12)


def test_head_applies_the_enhancer_to_the_attended_map():
    """With D = 1 and S = 0 (saturated heads), the model equals an enhancer-free copy whose attended
    map is scaled by (1 + alpha): the head uses enhance() on F_attn, nothing else."""
    torch.manual_seed(5)
    model = randomised(GMM(TINY)).double()
    plain = GMM(dataclasses.replace(TINY, use_enhancer=False)).double().eval()
    plain.load_state_dict({k: v for k, v in model.state_dict().items() if k in plain.state_dict()})
    alpha = 0.3
    with torch.no_grad():
        model.alpha.fill_(alpha)
        for head, bias in ((model.dynamic_head, 60.0), (model.static_head, -60.0)):
            head.weight.zero_()
            head.bias.fill_(bias)
        plain.attn_out.weight.mul_(1 + alpha)
        plain.attn_out.bias.mul_(1 + alpha)
    features, cues = random_inputs(TINY, frames=4, dtype=torch.float64)
    queue, queue_cue = features[None, :3], cues[None, :3]
    with torch.no_grad():
        assert torch.allclose(model(features[3:], queue, cues[3:], queue_cue), plain(features[3:], queue, cues[3:], queue_cue),
                              atol=1e-10)


def test_cue_encoding_is_the_documented_formula():
    """g(c) = [sign(c) log(1 + |c| / cue_scale), sign(r) log(1 + |r|)] with r = c / (mean_frame |c| + floor)."""
    model = GMM(TINY)
    cue = torch.randn(2, 3, 4, 2, dtype=torch.float64) * 3
    magnitude = torch.sqrt((cue**2).sum(dim=-1, keepdim=True))
    relative = cue / (magnitude.mean(dim=(1, 2), keepdim=True) + GMM_FRAME_FLOOR)
    expected = torch.cat([torch.sign(cue) * torch.log(1 + cue.abs() / TINY.cue_scale),
                          torch.sign(relative) * torch.log(1 + relative.abs())], dim=-1)
    assert torch.allclose(model.transform_cue(cue), expected, atol=1e-12)


def test_median_relative_cue_is_the_documented_formula():
    """With cue_median_floor f: a third pair of channels sign(q) log(1 + |q|), q = c / (median_frame |c| + f),
    each frame of a batch by its own median; a mover over half the frame does not move the median."""
    config = dataclasses.replace(TINY, cue_median_floor=0.05)
    model = GMM(config)
    assert model.input_proj.in_features == TINY.feature_dim + 3 * TINY.cue_channels == TINY.feature_dim + config.cue_inputs
    cue = torch.randn(2, 3, 5, 2, dtype=torch.float64)
    magnitude = torch.sqrt((cue**2).sum(dim=-1))
    medians = torch.stack([m.flatten().median() for m in magnitude])  # lower median of the 15 positions per frame
    quotient = cue / (medians[:, None, None, None] + 0.05)
    encoded = model.transform_cue(cue)
    assert encoded.shape == (2, 3, 5, 6)
    assert torch.allclose(encoded[..., :4], GMM(TINY).transform_cue(cue), atol=1e-12)
    assert torch.allclose(encoded[..., 4:], torch.sign(quotient) * torch.log1p(quotient.abs()), atol=1e-12)
    background = torch.full((1, 4, 4, 2), 0.01, dtype=torch.float64)
    mover = background.clone()
    mover[:, :, :2] = 5.0  # 8 of 16 positions move fast
    assert torch.allclose(model.transform_cue(mover)[..., 4:][:, :, 2:], model.transform_cue(background)[..., 4:][:, :, 2:])
    with pytest.raises(ValueError, match="cue_median_floor"):
        GMMConfig(cue_median_floor=0.0)


@pytest.mark.parametrize(
    "config",
    [
        TINY,
        dataclasses.replace(TINY, cue_median_floor=0.05),
        dataclasses.replace(TINY, cue_channels=0),
        dataclasses.replace(TINY, queue_length=0),
        dataclasses.replace(TINY, queue_stride=3),
        dataclasses.replace(TINY, use_enhancer=False, slot_encoding=False, positional_encoding=False, spatial_kernel=0),
        dataclasses.replace(TINY, mask_feedback=True),
        dataclasses.replace(TINY, mask_feedback=True, queue_length=0),
    ],
    ids=["cue", "cue-median", "features-only", "L0", "stride3", "plain", "feedback", "feedback-L0"],
)
def test_forward_shapes_and_stream_equals_reference(config):
    torch.manual_seed(0)
    model = randomised(GMM(config))
    features, cues = random_inputs(config, frames=10)
    reference = reference_logits(model, features, cues)
    streamed = stream_logits(model, features, cues)
    assert reference.shape == (10,) + GRID and reference.dtype == torch.float32
    assert torch.isfinite(reference).all()
    assert (reference - streamed).abs().max() <= 1e-5
    if config.queue_length and not config.mask_feedback:  # the oldest queued frame is t - s(L-1) - 1: frame 0 matters at that t, not after
        reach = config.queue_stride * (config.queue_length - 1) + 1
        changed = features.clone()
        changed[0] += 3.0
        assert not torch.allclose(stream_logits(model, changed, cues)[reach], streamed[reach], atol=1e-5)
        if reach + 1 < features.shape[0]:
            assert torch.allclose(stream_logits(model, changed, cues)[reach + 1], streamed[reach + 1], atol=1e-6)


def test_stream_is_causal():
    torch.manual_seed(1)
    model = randomised(GMM(TINY))
    features, cues = random_inputs(TINY, frames=8)
    changed_features, changed_cues = features.clone(), cues.clone()
    changed_features[5:] += 10.0
    changed_cues[5:] *= -4.0
    before, after = stream_logits(model, features, cues), stream_logits(model, changed_features, changed_cues)
    assert torch.equal(before[:5], after[:5])
    assert not torch.allclose(before[5:], after[5:])  # the change is visible, so the check can fail


def test_mask_feedback_is_a_causal_memory():
    """Without a queue, frame 0 reaches frames 1 and 2 through the fed-back probability only; later frames never matter."""
    torch.manual_seed(4)
    config = dataclasses.replace(TINY, mask_feedback=True, queue_length=0)
    model = randomised(GMM(config))
    features, cues = random_inputs(config, frames=6)
    base = stream_logits(model, features, cues)
    changed = features.clone()
    changed[0] += 5.0
    after = stream_logits(model, changed, cues)
    assert not torch.equal(after[1], base[1]) and not torch.equal(after[2], base[2])
    without_feedback = randomised(GMM(dataclasses.replace(config, mask_feedback=False)))
    assert torch.equal(stream_logits(without_feedback, changed, cues)[1:], stream_logits(without_feedback, features, cues)[1:])
    late = features.clone()
    late[3:] -= 5.0
    assert torch.equal(stream_logits(model, late, cues)[:3], base[:3])


def test_queue_matters_and_is_bounded():
    """Frame t sees frames t-L..t-1: changing frame t-L-1 changes nothing, frame t-1 does."""
    torch.manual_seed(2)
    model = randomised(GMM(TINY))
    features, cues = random_inputs(TINY, frames=6)
    base = stream_logits(model, features, cues)[5]
    too_old, recent = features.clone(), features.clone()
    too_old[5 - TINY.queue_length - 1] += 5.0
    recent[4] += 5.0
    assert torch.allclose(stream_logits(model, too_old, cues)[5], base, atol=1e-6)
    assert not torch.allclose(stream_logits(model, recent, cues)[5], base, atol=1e-4)


def test_gradcheck_float64():
    torch.manual_seed(3)
    model = randomised(GMM(dataclasses.replace(TINY, queue_length=2))).double()
    features, cues = random_inputs(model.config, frames=3, dtype=torch.float64, grid=(2, 3))
    current = features[2:3].clone().requires_grad_(True)
    queue = features[None, :2].clone().requires_grad_(True)
    cue = cues[2:3].clone().requires_grad_(True)
    queue_cue = cues[None, :2].clone()
    assert torch.autograd.gradcheck(lambda c, q, k: model(c, q, k, queue_cue), (current, queue, cue), eps=1e-6, atol=1e-5)
    # Parameters too: alpha and the slot encodings must receive gradients.
    model(current, queue, cue, queue_cue).sum().backward()
    assert model.alpha.grad is not None and model.alpha.grad.abs() > 0
    assert model.slot_keys.grad.abs().sum() > 0
    feedback = randomised(GMM(dataclasses.replace(TINY, queue_length=2, mask_feedback=True))).double()
    prior = torch.rand(1, 2, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda p: feedback(current, queue, cue, queue_cue, p), (prior,), eps=1e-6, atol=1e-5)


def test_wrong_inputs_raise_clear_errors():
    model = GMM(TINY).eval()
    features, cues = random_inputs(TINY, frames=1)
    queue = torch.zeros((1, TINY.queue_length) + GRID + (TINY.feature_dim,))
    with pytest.raises(InputDataError, match="channels"):
        model(torch.zeros((1,) + GRID + (5,)), queue[..., :5], cues, torch.zeros(queue.shape[:-1] + (2,)))
    with pytest.raises(InputDataError, match="queue must be"):
        model(features, queue[:, :1], cues, None)
    with pytest.raises(InputDataError, match="motion cue"):
        model(features, queue, None, None)
    with pytest.raises(InputDataError, match="features-only"):
        GMM(dataclasses.replace(TINY, cue_channels=0))(features, queue, cues, None)
    with pytest.raises(InputDataError, match="no mask feedback"):
        model(features, queue, cues, torch.zeros(queue.shape[:-1] + (2,)), torch.zeros((1,) + GRID))
    with pytest.raises(InputDataError, match="previous frame's probability"):
        GMM(dataclasses.replace(TINY, mask_feedback=True))(features, queue, cues, torch.zeros(queue.shape[:-1] + (2,)))
    stream = GMMStream(model, GRID)
    with pytest.raises(InputDataError, match="patch grid"):
        stream.step(torch.zeros(4, 4, TINY.feature_dim), torch.zeros(4, 4, 2))
    with pytest.raises(ValueError, match="multiple of heads"):
        GMMConfig(model_dim=10, heads=4)


def test_config_round_trip_and_positions():
    assert GMMConfig.from_dict(TINY.to_dict()) == TINY
    with pytest.raises(ValueError, match="unknown"):
        GMMConfig.from_dict({**TINY.to_dict(), "bogus": 1})
    enc = sine_positions(3, 5, 8)
    assert enc.shape == (3, 5, 8)
    assert not torch.allclose(enc[0, 0], enc[1, 0]) and not torch.allclose(enc[0, 0], enc[0, 1])
