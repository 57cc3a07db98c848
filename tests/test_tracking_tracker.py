"""The tracker (ggd_flow.tracking.tracker) end to end on rendered toy scenes, its degenerate inputs,
its config (ggd_flow.tracking.config), its per-frame inputs (ggd_flow.tracking.inputs) and the
external depth reader (ggd_flow.io.external_depth).

Scenes are small (96 x 128, 30 frames at 15 Hz, smooth camera path): a track takes about half a
second. Accuracy bounds are loose but far from what a broken tracker gives; the toy renders and
the solver are deterministic, so the numbers do not vary from run to run.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml
import zarr

from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.geometry import invert_pose, project, so3_exp, so3_log, transform_points
from ggd_flow.io.external_depth import external_depth_frames
from ggd_flow.metrics.trajectory import absolute_trajectory_error, evaluate_trajectory, path_length
from ggd_flow.toy import ToyConfig, generate, intrinsics
from ggd_flow.tracking.config import TrackingConfig
from ggd_flow.tracking.correspondence import Correspondences, grid_pixels
from ggd_flow.tracking.inputs import prior_depth_frames, static_weight_frames
from ggd_flow.tracking.tracker import Tracker, TrackingResult, track_sequence

ROOT = Path(__file__).resolve().parents[1]
HW = (96, 128)
GT = TrackingConfig(masks="gt")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def toy(seed: int, movers: int = 1, frames: int = 30) -> tuple[ToyConfig, list]:
    config = ToyConfig(seed=seed, frames=frames, size=HW, movers=movers, fps=15.0, speed=1.5, shake=0.0)
    return config, list(generate(config))


@pytest.fixture(scope="module")
def walker():
    """Seed 1 with one walking box, the default test scene."""
    return toy(1)


@pytest.fixture(scope="module")
def empty_room():
    """Seed 1 without movers (the same room and camera path as ``walker``)."""
    return toy(1, movers=0)


def static_weights(frames) -> list[np.ndarray]:
    return [(~f.mask).astype(np.float32) for f in frames]


def ones(count: int) -> list[np.ndarray]:
    return [np.ones(HW, np.float32) for _ in range(count)]


def gt_poses(frames) -> np.ndarray:  # [N, 4, 4]
    return np.stack([f.pose for f in frames])


def constant_trajectory_error(poses: np.ndarray) -> float:
    """ATE of the best constant position (the mean): what a tracker that never moves would score."""
    centred = poses[:, :3, 3] - poses[:, :3, 3].mean(axis=0)
    return float(np.sqrt(np.mean(np.sum(centred**2, axis=1))))


def rotation_errors_deg(truth: np.ndarray, estimate: np.ndarray) -> np.ndarray:  # [N]
    """Angle between the estimated and true rotations, both relative to the first frame."""
    relative = np.einsum("ij,njk->nik", invert_pose(truth[0]), truth)
    delta = np.swapaxes(relative[:, :3, :3], 1, 2) @ estimate[:, :3, :3]
    return np.degrees(np.linalg.norm(so3_log(delta), axis=1))


def check_result(result: TrackingResult, count: int) -> None:
    """The TrackingResult contract, whatever the input."""
    assert result.poses.shape == (count, 4, 4) and result.poses.dtype == np.float64
    assert np.isfinite(result.poses).all()
    np.testing.assert_allclose(result.poses[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (count, 1)))
    rotations = result.poses[:, :3, :3]
    np.testing.assert_allclose(rotations @ np.swapaxes(rotations, 1, 2), np.tile(np.eye(3), (count, 1, 1)), atol=1e-9)
    np.testing.assert_allclose(result.poses[0], np.eye(4), atol=1e-12)  # the first frame is the origin
    frames = result.keyframe_frames
    assert frames.dtype == np.int64 and frames[0] == 0 and np.all(np.diff(frames) > 0) and frames[-1] < count
    grid_hw = result.grid_pixels.shape[:2]
    assert result.keyframe_inverse_depth.shape == (len(frames), *grid_hw) and result.keyframe_inverse_depth.dtype == np.float32
    assert result.keyframe_confidence.shape == (len(frames), *grid_hw) and result.keyframe_confidence.dtype == np.float32
    assert np.isfinite(result.keyframe_inverse_depth).all() and np.all(result.keyframe_inverse_depth > 0)
    assert np.all(result.keyframe_confidence >= 0)
    assert result.keyframe_residual.shape == (len(frames),)
    assert isinstance(result.warnings, list) and isinstance(result.log, list)


# -- end to end ------------------------------------------------------------------------------------
def test_tracks_a_toy_sequence_with_gt_masks(walker):
    config, frames = walker
    result = track_sequence(GT, [f.rgb for f in frames], static_weights(frames), intrinsics(config), HW)
    check_result(result, len(frames))
    truth = gt_poses(frames)
    ate = absolute_trajectory_error(truth, result.poses, "sim3")
    length = path_length(truth)
    assert length > 0.4  # a real path: 2 s of a brisk handheld sweep
    assert ate["rmse"] < 0.05 * length, (ate["rmse"], length)
    assert ate["rmse"] < 0.2 * constant_trajectory_error(truth)
    assert rotation_errors_deg(truth, result.poses).max() < 1.0
    assert result.warnings == [] and not result.metric_scale
    assert 3 <= len(result.keyframe_frames) <= 10
    # The timed evaluation (what the evaluate stage computes) agrees.
    times = np.array([f.timestamp for f in frames])
    assert evaluate_trajectory((times, truth), (times, result.poses))["rmse"] == pytest.approx(ate["rmse"])
    # The optimisation log: warmup then backend, every cost finite, the backend's last no worse than its first.
    phases = [row["phase"] for row in result.log]
    assert phases[0] == "warmup" and phases[-1] == "backend" and set(phases) <= {"warmup", "frontend", "backend"}
    assert all(np.isfinite(row["cost"]) and row["active_edges"] > 0 for row in result.log)
    backend = [row["cost"] for row in result.log if row["phase"] == "backend"]
    assert backend[-1] <= backend[0]
    assert np.isfinite(result.keyframe_residual).all() and np.all(result.keyframe_residual < 2.0)  # pixels


def test_keyframe_depth_matches_the_rendered_depth_up_to_scale(walker):
    """The solver's inverse depths, brought to metres with the trajectory's Sim(3) scale, match the toy's depth."""
    config, frames = walker
    result = track_sequence(GT, [f.rgb for f in frames], static_weights(frames), intrinsics(config), HW)
    scale = absolute_trajectory_error(gt_poses(frames), result.poses, "sim3")["scale"]  # metres per solver unit
    grid = result.grid_pixels.reshape(-1, 2)
    u, v = np.round(grid[:, 0]).astype(int), np.round(grid[:, 1]).astype(int)
    errors = []
    for number, index in enumerate(result.keyframe_frames):
        truth = frames[index].depth[v, u]
        estimate = scale / result.keyframe_inverse_depth[number].reshape(-1)
        trusted = (result.keyframe_confidence[number].reshape(-1) > 0.5) & (truth > 0) & ~frames[index].mask[v, u]
        assert trusted.mean() > 0.3
        errors.append(np.abs(estimate[trusted] / truth[trusted] - 1.0))
    assert np.median(np.concatenate(errors)) < 0.1


def exact_correspondences(frames, config: ToyConfig, stride: int):
    """A correspondence source from the toy's depth and poses (the tracker's plug-in protocol):
    every grid pixel of frame i projected into frame j, confidence 1 where it lands inside."""
    camera = intrinsics(config)
    by_image = {cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY).tobytes(): f for f in frames}
    grid = grid_pixels(config.size, stride)
    calls = []

    def one_way(fi, fj) -> Correspondences:
        # Cell centres sit between four pixels: average their depths.
        u0, v0 = np.floor(grid[..., 0]).astype(int), np.floor(grid[..., 1]).astype(int)
        depth = (fi.depth[v0, u0] + fi.depth[v0 + 1, u0] + fi.depth[v0, u0 + 1] + fi.depth[v0 + 1, u0 + 1]) / 4
        points = np.stack([(grid[..., 0] - camera[0, 2]) / camera[0, 0] * depth, (grid[..., 1] - camera[1, 2]) / camera[1, 1] * depth, depth], -1)
        uv, z = project(transform_points(invert_pose(fj.pose) @ fi.pose, points), camera)
        h, w = config.size
        inside = (uv[..., 0] >= 0) & (uv[..., 0] <= w - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= h - 1) & (z > 0) & (depth > 0)
        return Correspondences(uv.astype(np.float32), inside.astype(np.float32))

    def source(gray_i, gray_j):
        fi, fj = by_image[gray_i.tobytes()], by_image[gray_j.tobytes()]
        calls.append((fi.index, fj.index))
        return one_way(fi, fj), one_way(fj, fi)

    return source, calls


def test_exact_correspondences_give_an_almost_exact_trajectory(empty_room):
    """With perfect correspondences only the solver and the frontend's bookkeeping are left: near-zero error."""
    config, frames = empty_room
    source, calls = exact_correspondences(frames, config, 8)
    result = track_sequence(TrackingConfig(masks="none"), [f.rgb for f in frames], ones(len(frames)), intrinsics(config), HW,
                            correspondences=source)
    check_result(result, len(frames))
    truth = gt_poses(frames)
    ate = absolute_trajectory_error(truth, result.poses, "sim3")
    assert ate["rmse"] < 0.005 * path_length(truth)
    assert rotation_errors_deg(truth, result.poses).max() < 0.2
    assert calls and all(i != j for i, j in calls)  # the plug-in was used, never on a frame with itself


def moving_patch_sequence(frames) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The frames with a 40 x 40 textured square sliding left 5 px per frame (against the camera's motion),
    and its mask."""
    texture = cv2.resize(np.random.default_rng(0).integers(0, 255, (10, 10, 3), dtype=np.uint8), (40, 40), interpolation=cv2.INTER_NEAREST)
    images, masks = [], []
    for i, frame in enumerate(frames):
        image, mask = frame.rgb.copy(), np.zeros(HW, bool)
        left = 110 - 5 * i
        cols = slice(max(left, 0), min(left + 40, HW[1]))
        if cols.start < cols.stop:
            image[20:60, cols] = texture[:, cols.start - left : cols.stop - left]
            mask[20:60, cols] = True
        images.append(image)
        masks.append(mask)
    return images, masks


def test_static_weights_remove_a_moving_object(empty_room):
    """A square sliding through the view drags an unmasked tracker; its mask as static weight brings the error back down."""
    config, frames = empty_room
    images, masks = moving_patch_sequence(frames)
    truth = gt_poses(frames)
    masked = track_sequence(GT, images, [(~m).astype(np.float32) for m in masks], intrinsics(config), HW)
    unmasked = track_sequence(GT, images, ones(len(frames)), intrinsics(config), HW)
    masked_ate = absolute_trajectory_error(truth, masked.poses, "sim3")["rmse"]
    unmasked_ate = absolute_trajectory_error(truth, unmasked.poses, "sim3")["rmse"]
    assert masked_ate < 0.05 * path_length(truth)
    assert masked_ate < 0.6 * unmasked_ate, (masked_ate, unmasked_ate)


def test_gt_depth_prior_gives_metric_scale(walker):
    config, frames = walker
    result = track_sequence(TrackingConfig(masks="gt", depth_prior="gt"), [f.rgb for f in frames], static_weights(frames),
                            intrinsics(config), HW, priors=[f.depth for f in frames])
    check_result(result, len(frames))
    assert result.metric_scale
    truth = gt_poses(frames)
    sim3 = absolute_trajectory_error(truth, result.poses, "sim3")
    assert sim3["scale"] == pytest.approx(1.0, abs=0.1)  # already in metres
    assert absolute_trajectory_error(truth, result.poses, "se3")["rmse"] < 0.05 * path_length(truth)


@pytest.mark.parametrize(
    "options",
    [
        {"window": 3, "warmup_keyframes": 2, "fixed_in_window": 1},  # frontend windows that leave keyframe 0 out
        {"temporal_radius": 1, "motion_threshold": 4.0},  # backend proximity edges to older keyframes
    ],
)
def test_sliding_window_and_proximity_edges(walker, options):
    config, frames = walker
    tracking = TrackingConfig(masks="gt", **options)
    tracker = Tracker(tracking, intrinsics(config), HW)
    for frame, weight in zip(frames, static_weights(frames)):
        tracker.add_frame(frame.rgb, weight)
    result = tracker.finish()
    check_result(result, len(frames))
    truth = gt_poses(frames)
    assert absolute_trajectory_error(truth, result.poses, "sim3")["rmse"] < 0.05 * path_length(truth)
    windows = [row["window"] for row in result.log if row["phase"] == "frontend"]
    if "window" in options:
        assert windows and max(windows) == 3 and len(result.keyframe_frames) > 3
    else:
        # Edges beyond the temporal links: the backend found older keyframes that still overlap.
        assert any(abs(i - j) > tracking.temporal_radius for i, j in tracker.edges)
    assert all((j, i) in tracker.edges for i, j in tracker.edges)  # every link goes both ways


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_solver_matches_cpu(walker):
    config, frames = walker
    images, weights = [f.rgb for f in frames[:12]], static_weights(frames[:12])
    cpu = track_sequence(GT, images, weights, intrinsics(config), HW)
    cuda = track_sequence(TrackingConfig(masks="gt", device="cuda"), images, weights, intrinsics(config), HW)
    np.testing.assert_array_equal(cuda.keyframe_frames, cpu.keyframe_frames)
    np.testing.assert_allclose(cuda.poses, cpu.poses, atol=1e-6)


def test_tracker_streams_frames_like_track_sequence(walker):
    config, frames = walker
    tracker = Tracker(GT, intrinsics(config), HW)
    for frame, weight in zip(frames[:12], static_weights(frames[:12])):
        tracker.add_frame(frame.rgb, weight)
    streamed = tracker.finish()
    batch = track_sequence(GT, [f.rgb for f in frames[:12]], static_weights(frames[:12]), intrinsics(config), HW)
    np.testing.assert_array_equal(streamed.poses, batch.poses)
    np.testing.assert_array_equal(streamed.keyframe_frames, batch.keyframe_frames)


def test_tracker_rejects_wrong_inputs(walker):
    config, frames = walker
    with pytest.raises(AssertionError, match="intrinsics are 3x3"):
        Tracker(GT, np.eye(4), HW)
    tracker = Tracker(GT, intrinsics(config), HW)
    with pytest.raises(AssertionError, match="frame 0"):
        tracker.add_frame(frames[0].rgb, np.ones((HW[0], HW[1] + 1), np.float32))
    with pytest.raises(AssertionError, match="frame 0"):
        tracker.add_frame(frames[0].rgb[:-1], np.ones(HW, np.float32))
    with pytest.raises(AssertionError, match="prior depth"):
        tracker.add_frame(frames[0].rgb, np.ones(HW, np.float32), np.ones((10, 10), np.float32))


# -- degenerate input ------------------------------------------------------------------------------
def test_entirely_dynamic_frames_in_the_middle_warn_and_stay_finite(walker, caplog):
    config, frames = walker
    weights = static_weights(frames)
    for index in range(10, 14):
        weights[index] = np.zeros(HW, np.float32)
    with caplog.at_level(logging.WARNING, logger="ggd_flow.tracking"):
        result = track_sequence(GT, [f.rgb for f in frames], weights, intrinsics(config), HW)
    check_result(result, len(frames))
    for index in range(10, 14):
        assert any(f"frame {index}:" in w and "masked as moving" in w for w in result.warnings)
        assert f"frame {index}: almost every pixel is masked as moving" in caplog.text
    assert not any("frame 9:" in w or "frame 14:" in w for w in result.warnings)
    truth = gt_poses(frames)
    assert absolute_trajectory_error(truth, result.poses, "sim3")["rmse"] < 0.25 * constant_trajectory_error(truth)


def test_every_frame_dynamic_warns_and_stays_at_the_origin(walker):
    config, frames = walker
    result = track_sequence(GT, [f.rgb for f in frames[:10]], [np.zeros(HW, np.float32)] * 10, intrinsics(config), HW)
    check_result(result, 10)
    assert sum("masked as moving" in w for w in result.warnings) == 10
    np.testing.assert_allclose(result.poses, np.tile(np.eye(4), (10, 1, 1)), atol=1e-9)


def test_no_camera_motion_warns_and_keeps_the_identity(walker):
    config, frames = walker
    result = track_sequence(GT, [frames[0].rgb] * 12, [static_weights(frames)[0]] * 12, intrinsics(config), HW)
    check_result(result, 12)
    assert any("barely moved" in w for w in result.warnings)
    np.testing.assert_allclose(result.poses, np.tile(np.eye(4), (12, 1, 1)), atol=1e-6)


def rotation_sequence(count: int, rate: np.ndarray) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """A camera turning about its optical centre: a wider toy render warped by the homography K R^T K_wide^-1.

    Returns K ``[3, 3]``, the images and the true rotations (camera-to-world, frame 0 = identity)."""
    focal = (HW[1] / 2.0) / np.tan(np.deg2rad(62.0) / 2.0)
    wide_hw = (160, 256)  # the same focal length, so no pixel of a view ever falls outside the render
    wide_fov = float(np.degrees(2 * np.arctan(wide_hw[1] / 2.0 / focal)))
    wide = ToyConfig(seed=1, frames=2, size=wide_hw, movers=0, hfov_deg=wide_fov)
    wide_image = next(iter(generate(wide))).rgb
    wide_k, camera = intrinsics(wide), np.array([[focal, 0, (HW[1] - 1) / 2], [0, focal, (HW[0] - 1) / 2], [0, 0, 1]])
    rotations = [so3_exp(rate * i) for i in range(count)]
    images = [cv2.warpPerspective(wide_image, camera @ r.T @ np.linalg.inv(wide_k), HW[::-1], flags=cv2.INTER_LINEAR) for r in rotations]
    return camera, images, rotations


def test_pure_rotation_gives_finite_near_pure_rotations():
    rate = np.array([0.0, 0.02, 0.004])  # yaw 1.15 deg per frame and a little roll: 17 deg over the sequence
    camera, images, rotations = rotation_sequence(16, rate)
    assert all(image.min(axis=2).max() > 0 for image in images)  # every view inside the render
    result = track_sequence(TrackingConfig(masks="none"), images, ones(16), camera, HW)
    check_result(result, 16)
    estimated = so3_log(result.poses[:, :3, :3])
    truth = np.stack([so3_log(r) for r in rotations])
    angle, true_angle = np.linalg.norm(estimated, axis=1), np.linalg.norm(truth, axis=1)
    # Roughly right: with no depth prior, part of a turn of a 62-degree view can pass for a sideways step.
    np.testing.assert_allclose(angle[1:], true_angle[1:], rtol=0.3)
    cosine = np.sum(estimated[1:] * truth[1:], axis=1) / (angle[1:] * true_angle[1:])
    assert np.all(cosine > 0.95)  # about the right axis
    # No parallax, so no translation: what is left is small against the (normalised, ~1) scene depth.
    assert np.abs(result.poses[:, :3, 3]).max() < 0.1


def test_textureless_sequence_warns_and_stays_finite():
    grey = [np.full(HW + (3,), 128, np.uint8)] * 10
    result = track_sequence(TrackingConfig(masks="none"), grey, ones(10), intrinsics(ToyConfig(size=HW)), HW)
    check_result(result, 10)
    assert any("barely moved" in w for w in result.warnings)
    np.testing.assert_allclose(result.poses, np.tile(np.eye(4), (10, 1, 1)), atol=1e-6)


def test_a_single_frame_is_the_origin(walker, caplog):
    config, frames = walker
    with caplog.at_level(logging.WARNING, logger="ggd_flow.tracking"):
        result = track_sequence(GT, [frames[0].rgb], static_weights(frames[:1]), intrinsics(config), HW)
    check_result(result, 1)
    np.testing.assert_array_equal(result.poses[0], np.eye(4))
    assert result.keyframe_frames.tolist() == [0] and result.log == []
    assert any("only 1 frame" in w for w in result.warnings) and "only 1 frame" in caplog.text
    assert np.isnan(result.keyframe_residual).all()  # no edge leaves the only keyframe


def test_two_frames_warn_and_stay_finite(walker):
    config, frames = walker
    result = track_sequence(GT, [f.rgb for f in frames[:2]], static_weights(frames[:2]), intrinsics(config), HW)
    check_result(result, 2)
    assert any("only 2 frame" in w for w in result.warnings)
    # The second frame moved by a few millimetres and a fraction of a degree: its pose stays near the first.
    assert rotation_errors_deg(gt_poses(frames[:2]), result.poses).max() < 1.0


def test_a_short_sequence_is_optimised_or_warned_about(walker):
    config, frames = walker
    result = track_sequence(GT, [f.rgb for f in frames[:8]], static_weights(frames[:8]), intrinsics(config), HW)
    check_result(result, 8)
    assert len(result.keyframe_frames) >= 2 or result.warnings


def test_no_frames_at_all():
    result = track_sequence(GT, [], [], intrinsics(ToyConfig(size=HW)), HW)
    assert result.poses.shape == (0, 4, 4) and result.keyframe_frames.shape == (0,)


# -- config -----------------------------------------------------------------------------------------
def test_config_defaults_are_the_catalog_values():
    block = yaml.safe_load((ROOT / "catalog.yaml").read_text())["params"]["tracking"]
    assert TrackingConfig.from_params(block) == TrackingConfig()


@pytest.mark.parametrize(
    "values, words",
    [
        ({"masks": "x"}, "tracking.masks is 'x'"),
        ({"masks": "gt", "static_weight": "prob"}, "tracking.static_weight: prob needs tracking.masks: gmm"),
        ({"masks": "none", "static_weight": "prob"}, "tracking.static_weight"),
        ({"static_weight": "soft"}, "tracking.static_weight is 'soft'"),
        ({"depth_prior": "external"}, "tracking.depth_prior: external needs tracking.depth_prior_path"),
        ({"depth_prior": "metric3d"}, "tracking.depth_prior is 'metric3d'"),
        ({"flow_preset": "slow"}, "tracking.flow_preset"),
        ({"huber": 0.0}, "tracking.huber is 0.0"),
        ({"huber": -1.5}, "tracking.huber"),
        ({"grid_stride": 0}, "tracking.grid_stride"),
        ({"grid_stride": True}, "tracking.grid_stride"),
        ({"window": "25"}, "tracking.window"),
        ({"consistency_sigma": 0}, "tracking.consistency_sigma"),
        ({"static_floor": 1.5}, "tracking.static_floor"),
        ({"fixed_in_window": 0}, "tracking.fixed_in_window"),
        ({"fixed_in_window": 25, "window": 25}, "tracking.fixed_in_window"),
        ({"warmup_keyframes": 1}, "tracking.warmup_keyframes"),
        ({"device": "tpu"}, "tracking.device"),
    ],
)
def test_config_rejects_bad_values_naming_the_key(values, words):
    with pytest.raises(CatalogError, match=words.replace(".", r"\.").replace("(", r"\(")):
        TrackingConfig.from_params(values)


@pytest.mark.parametrize(
    "values, words",
    [
        pytest.param({"grid_stride": 3.5}, "tracking.grid_stride"),
        pytest.param({"temporal_radius": 1.5}, "tracking.temporal_radius"),
        pytest.param({"huber": float("nan")}, "tracking.huber"),
        pytest.param({"static_floor": "a"}, "tracking.static_floor"),
        pytest.param({"flow_finest_scale": -3}, "tracking.flow_finest_scale"),
        pytest.param({"lambda_smooth": -1.0}, "tracking.lambda_smooth"),
        pytest.param({"lambda_depth": -0.1}, "tracking.lambda_depth"),
    ],
)
def test_config_rejects_unchecked_values(values, words):
    with pytest.raises(CatalogError, match=words.replace(".", r"\.")):
        TrackingConfig.from_params(values)


def test_config_from_params_rejects_unknown_keys():
    with pytest.raises(CatalogError, match=r"unknown key\(s\) \['hubber'\] in params\.tracking"):
        TrackingConfig.from_params({"hubber": 2.0})
    config = TrackingConfig.from_params({"masks": "gt", "huber": 2.0, "depth_prior": "external", "depth_prior_path": "/x/{seq}.zarr"})
    assert config.huber == 2.0 and config.masks == "gt" and config.depth_prior_path == "/x/{seq}.zarr"


# -- inputs -----------------------------------------------------------------------------------------
SHAPE = (3, 4, 5)


def random_masks(seed=0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    prob = rng.random(SHAPE).astype(np.float16)
    return prob, prob > 0.5


def test_static_weight_none_is_all_ones():
    weights = list(static_weight_frames(TrackingConfig(masks="none"), "s", SHAPE, None, None))
    assert len(weights) == 3 and all(w.shape == SHAPE[1:] and w.dtype == np.float32 and np.all(w == 1) for w in weights)


def test_static_weight_gt_is_one_minus_the_mask():
    _, mask = random_masks()
    weights = np.stack(list(static_weight_frames(GT, "s", SHAPE, None, mask)))
    assert weights.dtype == np.float32
    np.testing.assert_array_equal(weights, (~mask).astype(np.float32))


def test_static_weight_gmm_mask_and_prob():
    prob, mask = random_masks(1)
    group = {"prob": prob, "mask": mask}
    hard = np.stack(list(static_weight_frames(TrackingConfig(masks="gmm"), "s", SHAPE, group, None)))
    np.testing.assert_array_equal(hard, (~mask).astype(np.float32))
    soft = np.stack(list(static_weight_frames(TrackingConfig(masks="gmm", static_weight="prob"), "s", SHAPE, group, None)))
    assert soft.dtype == np.float32
    np.testing.assert_allclose(soft, 1.0 - prob.astype(np.float32))
    assert soft.min() >= 0 and soft.max() <= 1


def test_static_weight_reads_lazy_zarr_groups(tmp_path):
    prob, mask = random_masks(2)
    group = zarr.open_group(str(tmp_path / "masks.zarr"), mode="w", zarr_format=3)
    group.create_array("prob", data=prob, chunks=(1, 4, 5))
    group.create_array("mask", data=mask, chunks=(1, 4, 5))
    opened = zarr.open_group(str(tmp_path / "masks.zarr"), mode="r")
    weights = np.stack(list(static_weight_frames(TrackingConfig(masks="gmm"), "s", SHAPE, opened, None)))
    np.testing.assert_array_equal(weights, (~mask).astype(np.float32))


def test_static_weight_missing_sources_are_refused_naming_the_sequence():
    with pytest.raises(CatalogError, match="sequence 'walk_7' has no ground-truth masks; use gmm or none"):
        list(static_weight_frames(GT, "walk_7", SHAPE, None, None))
    with pytest.raises(InputDataError, match=r"sequence 'walk_7' has no motion masks; run: ggd-flow run --stage masks --seq walk_7"):
        list(static_weight_frames(TrackingConfig(masks="gmm"), "walk_7", SHAPE, None, None))


def test_static_weight_wrong_shapes_are_refused():
    prob, mask = random_masks()
    with pytest.raises(InputDataError, match=r"sequence 's': gt_masks is \(3, 4, 6\) but the frames are \(3, 4, 5\)"):
        list(static_weight_frames(GT, "s", SHAPE, None, np.zeros((3, 4, 6), bool)))
    with pytest.raises(InputDataError, match=r"masks/prob is \(2, 4, 5\)"):
        list(static_weight_frames(TrackingConfig(masks="gmm", static_weight="prob"), "s", SHAPE, {"prob": prob[:2], "mask": mask}, None))
    with pytest.raises(InputDataError, match=r"masks/mask is \(3, 5, 4\)"):
        list(static_weight_frames(TrackingConfig(masks="gmm"), "s", SHAPE, {"prob": prob, "mask": np.zeros((3, 5, 4), bool)}, None))


def test_prior_depth_none_and_gt():
    assert prior_depth_frames(TrackingConfig(), "s", SHAPE, None, []) is None
    depth = np.random.default_rng(0).random(SHAPE).astype(np.float32) * 4
    frames = list(prior_depth_frames(TrackingConfig(depth_prior="gt"), "s", SHAPE, depth, ["a", "b", "c"]))
    assert len(frames) == 3 and all(f.dtype == np.float32 and f.shape == SHAPE[1:] for f in frames)
    np.testing.assert_array_equal(np.stack(frames), depth)


def test_prior_depth_gt_missing_or_wrong_is_refused():
    with pytest.raises(CatalogError, match="sequence 'fr3_walk' has no depth"):
        prior_depth_frames(TrackingConfig(depth_prior="gt"), "fr3_walk", SHAPE, None, [])
    with pytest.raises(InputDataError, match=r"gt_depth is \(3, 4, 4\)"):
        prior_depth_frames(TrackingConfig(depth_prior="gt"), "s", SHAPE, np.zeros((3, 4, 4), np.float32), [])


def test_prior_depth_external_replaces_seq_in_the_path(tmp_path):
    depth = np.random.default_rng(3).random(SHAPE).astype(np.float32) + 0.5
    zarr.create_array(str(tmp_path / "walk.zarr"), data=depth, chunks=(1, 4, 5), zarr_format=3)
    config = TrackingConfig(depth_prior="external", depth_prior_path=str(tmp_path / "{seq}.zarr"))
    frames = list(prior_depth_frames(config, "walk", SHAPE, None, ["a.png", "b.png", "c.png"]))
    np.testing.assert_allclose(np.stack(frames), depth)


# -- external depth ---------------------------------------------------------------------------------
def test_external_depth_from_a_zarr_array(tmp_path):
    depth = np.random.default_rng(4).random(SHAPE).astype(np.float32) * 5
    depth[0, 0, 0], depth[1, 1, 1], depth[2, 2, 2] = np.nan, -1.0, np.inf  # unknown: 0
    zarr.create_array(str(tmp_path / "d.zarr"), data=depth, chunks=(1, 4, 5), zarr_format=3)
    frames = np.stack(list(external_depth_frames(tmp_path / "d.zarr", ["a", "b", "c"], SHAPE[1:])))
    assert frames.dtype == np.float32 and frames.shape == SHAPE
    expected = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
    np.testing.assert_array_equal(frames, expected)


def test_external_depth_of_another_size_is_resized_nearest(tmp_path):
    small = np.arange(2 * 2 * 3, dtype=np.float32).reshape(3, 2, 2) + 1.0
    zarr.create_array(str(tmp_path / "d.zarr"), data=small, chunks=(1, 2, 2), zarr_format=3)
    frames = np.stack(list(external_depth_frames(tmp_path / "d.zarr", ["a", "b", "c"], (4, 6))))
    assert frames.shape == (3, 4, 6)
    assert set(np.unique(frames[1])) == set(np.unique(small[1]))  # nearest neighbour: no invented depths
    np.testing.assert_array_equal(frames[2, :2, :3], np.full((2, 3), small[2, 0, 0]))


def test_external_depth_zarr_with_wrong_frame_count_is_refused(tmp_path):
    zarr.create_array(str(tmp_path / "d.zarr"), data=np.ones((2, 4, 5), np.float32), chunks=(1, 4, 5), zarr_format=3)
    with pytest.raises(InputDataError, match=r"d\.zarr is \(2, 4, 5\); an external depth array must be \[N, H, W\] with N = 3"):
        list(external_depth_frames(tmp_path / "d.zarr", ["a", "b", "c"], (4, 5)))


def write_depth_pngs(folder: Path, depth: np.ndarray, names: list[str]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for image, name in zip(depth, names):
        assert cv2.imwrite(str(folder / f"{Path(name).stem}.png"), np.round(image * 5000).astype(np.uint16))


def test_external_depth_from_a_png_folder(tmp_path):
    depth = (np.random.default_rng(5).random(SHAPE) * 6).astype(np.float32)
    depth[0, :2] = 0.0  # no measurement
    names = ["rgb/1305031102.175304.png", "rgb/1305031102.211214.png", "rgb/1305031102.243211.png"]
    write_depth_pngs(tmp_path / "depth", depth, names)
    frames = np.stack(list(external_depth_frames(tmp_path / "depth", names, SHAPE[1:])))
    assert frames.dtype == np.float32 and frames.shape == SHAPE
    np.testing.assert_allclose(frames, depth, atol=0.5 / 5000 + 1e-6)
    assert np.all(frames[0, :2] == 0.0)


def test_external_depth_missing_png_names_the_file_and_frame(tmp_path):
    names = ["rgb/0.000000.png", "rgb/0.033333.png", "rgb/0.066667.png"]
    write_depth_pngs(tmp_path / "depth", np.ones(SHAPE, np.float32), names)
    (tmp_path / "depth" / "0.033333.png").unlink()
    frames = external_depth_frames(tmp_path / "depth", names, SHAPE[1:])
    assert next(frames).shape == SHAPE[1:]
    with pytest.raises(InputDataError, match=r"0\.033333\.png is missing") as error:
        next(frames)
    assert error.value.frame == 1


def test_external_depth_missing_path_is_refused(tmp_path):
    with pytest.raises(InputDataError, match=r"tracking\.depth_prior_path .*nowhere does not exist"):
        list(external_depth_frames(tmp_path / "nowhere", ["a"], (4, 5)))
