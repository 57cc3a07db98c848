"""Static scenes and the start of a sequence (issue 18): the GMM stream's queue padding, the pixel
refiner's reach, the masks settings that choose them, the nothing-moves rule's helpers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ggd_flow.errors import CatalogError
from ggd_flow.metrics.masks import dilate
from ggd_flow.motion.gmm import GMM, GMMConfig, GMMStream, stream_logits
from ggd_flow.motion.infer import InferenceOptions, decide_mask, predict_sequence
from ggd_flow.motion.masks import MasksConfig
from ggd_flow.motion.postprocess import binarize, moving_threshold, nothing_moves
from ggd_flow.motion.refine import MaskRefiner, RefinerConfig

TINY = GMMConfig(feature_dim=6, cue_channels=2, queue_length=3, model_dim=8, heads=2, ffn_hidden=8, dropout=0.0)
GRID = (4, 5)


def model_and_inputs(seed: int = 0, frames: int = 6):
    torch.manual_seed(seed)
    model = GMM(TINY).eval()
    features = torch.randn(frames, *GRID, TINY.feature_dim)  # [N, H', W', C]
    cues = torch.randn(frames, *GRID, TINY.cue_channels)  # [N, H', W', K]
    cues[0] = 0  # frame 0 has no previous frame, so no cue (as the flow stage writes it)
    return model, features, cues


def reference(model: GMM, current: int, queue: list[int], queue_cues: list[int], features, cues) -> torch.Tensor:
    """``forward`` on frame ``current`` with an explicit queue (frame indices, oldest first)."""
    with torch.no_grad():
        return model(features[current][None], features[queue][None], cues[current][None], cues[queue_cues][None])[0]


def test_first_padding_queues_frame_zero_with_frame_ones_cue():
    """frame 0 attends over copies of itself; from frame 1 on the copies carry frame 1's cue (frame 0
    has none), and real frames replace them as they arrive."""
    model, features, cues = model_and_inputs()
    streamed = list(stream_logits(model, features.numpy(), cues.numpy(), "first"))
    torch.testing.assert_close(streamed[0], reference(model, 0, [0, 0, 0], [0, 0, 0], features, cues), atol=1e-5, rtol=0)
    torch.testing.assert_close(streamed[1], reference(model, 1, [0, 0, 0], [1, 1, 1], features, cues), atol=1e-5, rtol=0)
    torch.testing.assert_close(streamed[2], reference(model, 2, [0, 0, 1], [1, 1, 1], features, cues), atol=1e-5, rtol=0)
    torch.testing.assert_close(streamed[3], reference(model, 3, [0, 1, 2], [1, 1, 2], features, cues), atol=1e-5, rtol=0)
    torch.testing.assert_close(streamed[4], reference(model, 4, [1, 2, 3], [1, 2, 3], features, cues), atol=1e-5, rtol=0)


def test_padding_changes_only_the_frames_that_queue_padding_and_stays_causal():
    model, features, cues = model_and_inputs()
    zeros = list(stream_logits(model, features.numpy(), cues.numpy(), "zeros"))
    first = list(stream_logits(model, features.numpy(), cues.numpy(), "first"))
    assert not torch.allclose(zeros[1], first[1], atol=1e-4)
    # Frame 4's queue (frames 1..3) holds no padding with either rule.
    torch.testing.assert_close(zeros[4], first[4], atol=1e-5, rtol=0)
    changed = features.clone()
    changed[3:] += 1.0
    later = list(stream_logits(model, changed.numpy(), cues.numpy(), "first"))
    for t in range(3):
        assert torch.equal(later[t], first[t])


def test_unknown_queue_padding_is_refused():
    model, _, _ = model_and_inputs()
    with pytest.raises(ValueError, match="queue_padding is 'ones'"):
        GMMStream(model, GRID, "ones")
    with pytest.raises(ValueError, match="queue_padding"):
        InferenceOptions(queue_padding="ones")
    with pytest.raises(ValueError, match="refiner_reach"):
        InferenceOptions(refiner_reach=-1)


def test_nothing_moves_is_the_rule_binarize_applies():
    flat = np.full((8, 8), 0.4, np.float32)
    assert nothing_moves(flat) and moving_threshold(flat) is None and not binarize(flat, 0).any()
    blob = np.zeros((8, 8), np.float32)
    blob[2:4, 2:4] = 0.9
    threshold = moving_threshold(blob)
    assert not nothing_moves(blob) and threshold is not None
    np.testing.assert_array_equal(binarize(blob, 0), blob > threshold)


class OffsetRefiner(MaskRefiner):
    """A stand-in refiner that adds a fixed logit map, e.g. a region of its own far from the GMM's."""

    def __init__(self, offset: torch.Tensor):  # [H, W] logits added
        super().__init__(RefinerConfig(use_rgb=False, use_residual=False))
        self.offset = offset

    def forward(self, logits, residual=None, rgb=None, previous=None):  # [B, 1, H, W] -> [B, 1, H, W]
        return logits + self.offset


class FixedGMM(GMM):
    """A stand-in GMM whose patch logits are ``logits [H', W']`` on every frame."""

    def __init__(self, logits: torch.Tensor):
        super().__init__(GMMConfig(feature_dim=6, cue_channels=0, queue_length=2, model_dim=8, heads=2, dropout=0.0))
        self.fixed = logits
        self.eval()

    def head(self, tokens, keys, values):  # -> [B, H', W']
        return self.fixed[None].clone()


HW = (28, 35)  # the frame: 7 pixels per patch of GRID
FEATURES = np.zeros((2, *GRID, 6), np.float32)  # [N, H', W', C]; the stand-in GMM ignores them


def far_region_refiner() -> OffsetRefiner:
    offset = torch.zeros(HW)
    offset[20:28, 28:35] = 40.0  # the bottom-right corner, two patches from anything the GMM marks
    return OffsetRefiner(offset)


def test_refiner_reach_keeps_the_refined_mask_near_the_gmms_own():
    logits = torch.full(GRID, -8.0)
    logits[1, 1] = 8.0
    gmm = FixedGMM(logits)
    (alone,) = list(predict_sequence(gmm, FEATURES[:1], None, HW, 0))
    free = list(predict_sequence(gmm, FEATURES, None, HW, 0, far_region_refiner()))
    reach = 3
    near = list(predict_sequence(gmm, FEATURES, None, HW, 0, far_region_refiner(),
                                 options=InferenceOptions(refiner_reach=reach)))
    support = dilate(alone.prob > moving_threshold(alone.prob), reach)
    for unconstrained, limited in zip(free, near):
        np.testing.assert_array_equal(unconstrained.prob, limited.prob)  # the probability is left as it is
        assert unconstrained.mask[20:28, 28:35].all() and not limited.mask[20:28, 28:35].any()
        np.testing.assert_array_equal(limited.mask, unconstrained.mask & support)
        assert limited.mask.any()
        # the prediction carries its support, so a caller can decide the mask of another map the same way
        assert unconstrained.support is None
        np.testing.assert_array_equal(limited.support, support)
        np.testing.assert_array_equal(decide_mask(limited.prob, 0, limited.support, regions=False), limited.mask)


def test_refiner_reach_empties_a_frame_the_gmm_finds_static():
    """Flat GMM logits (nothing moves): whatever the refiner adds, the mask is empty."""
    gmm = FixedGMM(torch.full(GRID, -3.0))
    free = list(predict_sequence(gmm, FEATURES, None, HW, 1, far_region_refiner()))
    near = list(predict_sequence(gmm, FEATURES, None, HW, 1, far_region_refiner(),
                                 options=InferenceOptions(refiner_reach=7)))
    assert all(p.mask[20:28, 28:35].all() for p in free)
    assert not any(p.mask.any() for p in near)


def test_refiner_regions_keep_a_grown_region_whole_and_drop_new_ones():
    """regions=True: the refined mask's region that reaches into the support is kept whole (here it runs
    far beyond the reach), a region of the refiner's own (the far corner) is still dropped."""
    logits = torch.full(GRID, -8.0)
    logits[1, 1] = 8.0  # the GMM marks pixels 7..13 x 7..13
    offset = torch.zeros(HW)
    offset[7:14, 7:28] = 40.0  # the refiner extends that region 14 pixels to the right, past a reach of 3
    offset[20:28, 28:35] = 40.0  # and adds a region of its own
    gmm, refiner = FixedGMM(logits), OffsetRefiner(offset)
    free = list(predict_sequence(gmm, FEATURES, None, HW, 0, refiner))
    grown = list(predict_sequence(gmm, FEATURES, None, HW, 0, OffsetRefiner(offset),
                                  options=InferenceOptions(refiner_reach=3, refiner_regions=True)))
    near = list(predict_sequence(gmm, FEATURES, None, HW, 0, OffsetRefiner(offset),
                                 options=InferenceOptions(refiner_reach=3)))
    for unconstrained, regions, pixels in zip(free, grown, near):
        assert unconstrained.mask[7:14, 7:28].all() and unconstrained.mask[20:28, 28:35].all()
        assert regions.mask[7:14, 7:28].all() and not regions.mask[20:28, 28:35].any()
        assert not pixels.mask[7:14, 20:28].any()  # pixel reach: cut 3 pixels past the GMM's mask
        np.testing.assert_array_equal(regions.mask[:, :28], unconstrained.mask[:, :28])


def test_masks_settings_are_checked_and_become_inference_options():
    config = MasksConfig.from_params({"queue_padding": "zeros", "refiner_reach": None})
    assert config.inference_options() == InferenceOptions(queue_padding="zeros", refiner_reach=None, refiner_regions=True)
    assert MasksConfig().inference_options() == InferenceOptions(queue_padding="first", refiner_reach=7, refiner_regions=True)
    assert not MasksConfig(refiner_regions=False).inference_options().refiner_regions
    with pytest.raises(CatalogError, match=r"masks.queue_padding is 'last'; use one of \['zeros', 'first'\]"):
        MasksConfig(queue_padding="last")
    with pytest.raises(CatalogError, match="masks.refiner_reach is -2"):
        MasksConfig(refiner_reach=-2)
    with pytest.raises(CatalogError, match="masks.refiner_regions is 'yes'; use true or false"):
        MasksConfig.from_params({"refiner_regions": "yes"})
