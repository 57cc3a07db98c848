"""Aligning a relative depth prior (ggd_flow.depth.alignment), the tracker with a relative prior on toy depth under a
known per-frame affine distortion, and the tracking inputs of ``depth_prior: network`` (ggd_flow.tracking.inputs)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import zarr

from ggd_flow.depth.alignment import MIN_PIXELS, aligned_depth, fit_scale_shift
from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.metrics.trajectory import absolute_trajectory_error, path_length
from ggd_flow.toy import ToyConfig, generate, intrinsics
from ggd_flow.tracking.config import TrackingConfig
from ggd_flow.tracking.inputs import prior_depth_frames, relative_prior
from ggd_flow.tracking.tracker import track_sequence

pytestmark = pytest.mark.usefixtures("one_torch_thread")
HW = (96, 128)


def affine_rows(count: int = 3, pixels: int = 2000, seed: int = 0):
    """Inverse depth [K, P] and its affine distortion ``relative = (inverse - shift) / scale`` with known numbers."""
    generator = torch.Generator().manual_seed(seed)
    inverse = 0.2 + 2 * torch.rand(count, pixels, generator=generator, dtype=torch.float64)
    scale = torch.tensor([2.0, 0.5, 10.0], dtype=torch.float64)[:count]
    shift = torch.tensor([0.3, -0.1, 1.0], dtype=torch.float64)[:count]
    return inverse, (inverse - shift[:, None]) / scale[:, None], scale, shift


def test_fit_recovers_a_known_affine_exactly():
    inverse, relative, scale, shift = affine_rows()
    fitted_scale, fitted_shift, ok = fit_scale_shift(relative, inverse, torch.ones_like(relative))
    assert ok.all() and fitted_scale.shape == fitted_shift.shape == ok.shape == (3,)
    torch.testing.assert_close(fitted_scale, scale, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(fitted_shift, shift, rtol=1e-9, atol=1e-9)


def test_fit_is_robust_to_outliers_and_ignores_zero_weights():
    inverse, relative, scale, shift = affine_rows()
    target = inverse.clone()
    target[:, :400] *= 3.0  # a fifth of the pixels grossly wrong (mono-depth errors, missed movers)
    weight = torch.ones_like(relative)
    weight[:, 1800:] = 0.0
    target[:, 1800:] = -50.0  # never looked at
    fitted_scale, fitted_shift, ok = fit_scale_shift(relative, target, weight)
    assert ok.all()
    torch.testing.assert_close(fitted_scale, scale, rtol=2e-3, atol=0)
    torch.testing.assert_close(fitted_shift, shift, rtol=0, atol=2e-3 * scale.max().item())
    # Plain least squares (one iteration, no reweighting) is pulled far off by the same outliers.
    plain_scale, _, _ = fit_scale_shift(relative, target, weight, iterations=0)
    assert ((plain_scale / scale - 1).abs() > 0.2).all()


def test_untrustworthy_fits_are_flagged():
    inverse, relative, _, _ = affine_rows()
    weight = torch.ones_like(relative)
    flat = relative.clone()
    flat[0] = 0.7  # no spread
    weight[1, MIN_PIXELS - 1:] = 0.0  # too few pixels
    upside_down = inverse.clone()
    upside_down[2] = 3.0 - inverse[2]  # inverse depth falling as the relative value grows
    target = torch.stack([inverse[0], inverse[1], upside_down[2]])
    _, _, ok = fit_scale_shift(flat, target, weight)
    assert ok.tolist() == [False, False, False]


def test_fit_refuses_mismatched_shapes():
    with pytest.raises(AssertionError, match=r"expected \[K, P\]"):
        fit_scale_shift(torch.zeros(2, 5), torch.zeros(2, 5), torch.zeros(2, 4))


def test_aligned_depth_inverts_and_marks_unknowns():
    relative = np.array([[0.0, 1.0], [2.0, 0.1]], np.float32)
    depth = aligned_depth(relative, 2.0, -0.5)  # inverse depth 2 r - 0.5
    assert depth.dtype == np.float32 and depth.shape == (2, 2)
    np.testing.assert_allclose(depth, [[0.0, 1 / 1.5], [1 / 3.5, 0.0]], rtol=1e-6)  # r = 0 unknown, 2 r - 0.5 < 0 unknown


# -- the tracker with a relative prior -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def walker():
    config = ToyConfig(seed=1, frames=30, size=HW, movers=1, fps=15.0, speed=1.5, shake=0.0)
    return config, list(generate(config))


def test_tracker_aligns_a_relative_prior_with_a_known_affine_distortion(walker):
    """A network's relative output is modelled as scale_k / depth + shift_k with different numbers per frame."""
    config, frames = walker
    rng = np.random.default_rng(0)
    scales, shifts = 0.5 + rng.random(len(frames)), 0.2 * rng.random(len(frames))
    relative = [np.where(f.depth > 0, scales[i] / np.maximum(f.depth, 1e-6) + shifts[i], 0).astype(np.float32)
                for i, f in enumerate(frames)]
    statics = [(~f.mask).astype(np.float32) for f in frames]
    result = track_sequence(TrackingConfig(masks="gt", depth_prior="network"), [f.rgb for f in frames], statics,
                            intrinsics(config), HW, priors=relative, relative_prior=True)
    truth = np.stack([f.pose for f in frames])
    assert np.isfinite(result.poses).all() and not result.metric_scale  # a relative prior leaves the scale a gauge
    ate = absolute_trajectory_error(truth, result.poses, "sim3")
    assert ate["rmse"] < 0.03 * path_length(truth)
    affine = result.prior_affine
    assert affine.shape == (len(result.keyframe_frames), 2) and np.all(affine[:, 0] > 0)
    # Each keyframe's aligned prior is its tracked inverse depth, and both are the true one in the solver's units.
    grid = result.grid_pixels.reshape(-1, 2)
    u, v = np.round(grid[:, 0]).astype(int), np.round(grid[:, 1]).astype(int)
    for number, index in enumerate(result.keyframe_frames):
        static = ~frames[index].mask[v, u] & (frames[index].depth[v, u] > 0)
        aligned = affine[number, 0] * relative[index][v, u] + affine[number, 1]
        tracked = result.keyframe_inverse_depth[number].reshape(-1)
        true_inverse = ate["scale"] / frames[index].depth[v, u]  # metres per solver unit / metres
        assert np.median(np.abs(aligned[static] / tracked[static] - 1)) < 0.02
        assert np.median(np.abs(aligned[static] / true_inverse[static] - 1)) < 0.1


def test_a_relative_prior_needs_every_frame(walker):
    config, frames = walker
    with pytest.raises(AssertionError, match="a relative prior needs every frame's"):
        track_sequence(TrackingConfig(depth_prior="network"), [frames[0].rgb], [np.ones(HW, np.float32)], intrinsics(config),
                       HW, priors=[None], relative_prior=True)


# -- tracking inputs of depth_prior: network -------------------------------------------------------------------
def network_array(tmp_path, output: str | None, count: int = 3):
    path = tmp_path / f"depth_{output}_{count}.zarr"
    array = zarr.create_array(str(path), shape=(count, 4, 5), chunks=(1, 4, 5), dtype="float32", zarr_format=3)
    array[:] = np.arange(count * 20, dtype=np.float32).reshape(count, 4, 5)
    if output is not None:
        array.attrs["output"] = output
    return zarr.open_array(str(path), mode="r")


def test_network_prior_frames_and_kind(tmp_path):
    network = TrackingConfig(depth_prior="network")
    array = network_array(tmp_path, "relative")
    frames = list(prior_depth_frames(network, "s", (3, 4, 5), None, ["a", "b", "c"], array))
    assert len(frames) == 3 and frames[2].dtype == np.float32 and frames[2][0, 0] == 40.0
    assert relative_prior(network, array) and not relative_prior(TrackingConfig(depth_prior="gt"), None)
    assert not relative_prior(network, network_array(tmp_path, "metric"))
    assert network.external_depth_path("s") is None


def test_network_prior_problems_are_named(tmp_path):
    network = TrackingConfig(depth_prior="network")
    with pytest.raises(InputDataError, match="ggd-flow run --stage depth"):
        prior_depth_frames(network, "s", (3, 4, 5), None, [], None)
    with pytest.raises(InputDataError, match="output=None"):
        relative_prior(network, network_array(tmp_path, None))
    with pytest.raises(InputDataError, match=r"sequence 's': the depth stage's output is \(2, 4, 5\) but the frames are \(3, 4, 5\)"):
        prior_depth_frames(network, "s", (3, 4, 5), None, [], network_array(tmp_path, "metric", count=2))
    with pytest.raises(CatalogError, match="tracking.depth_prior is 'metric3d'"):
        TrackingConfig(depth_prior="metric3d")
