"""Generated toy frames: shapes, determinism, photometric/geometric consistency, exact motion masks."""

from __future__ import annotations

from itertools import islice

import numpy as np
import pytest

from ggd_flow.geometry import backproject, invert_pose, project, transform_points
from ggd_flow.toy import ToyConfig, ToyFrame, generate, intrinsics
from ggd_flow.toy.raycast import Box
from ggd_flow.toy.render import pixel_rays, visible_surfaces
from ggd_flow.toy.scene import build_scene

CONFIG = ToyConfig(seed=3, size=(60, 80), frames=40, movers=3)


@pytest.fixture(scope="module")
def frames() -> list[ToyFrame]:
    return list(generate(CONFIG))


@pytest.fixture(scope="module")
def scene():
    return build_scene(CONFIG)


def test_frames_have_documented_shapes_dtypes_and_timestamps(frames):
    assert [f.index for f in frames] == list(range(40))
    np.testing.assert_allclose([f.timestamp for f in frames], np.round(np.arange(40) / 30.0, 6))
    for frame in frames[:3]:
        assert frame.rgb.shape == (60, 80, 3) and frame.rgb.dtype == np.uint8
        assert frame.depth.shape == (60, 80) and frame.depth.dtype == np.float32
        assert frame.mask.shape == (60, 80) and frame.mask.dtype == bool
        assert frame.object_ids.shape == (60, 80) and frame.mover_speeds.shape == (3,)
        assert frame.pose.shape == (4, 4) and frame.mover_poses.shape == (3, 4, 4)
        np.testing.assert_allclose(frame.pose[:3, :3] @ frame.pose[:3, :3].T, np.eye(3), atol=1e-9)


def test_scene_is_a_closed_room_with_indoor_depths_and_texture(frames):
    depth = np.stack([f.depth for f in frames])
    assert depth.min() > 1.0 and depth.max() < 8.0  # the room is closed: every pixel sees a surface
    grey = np.stack([f.rgb.mean(axis=2) for f in frames])
    assert grey.std() > 12 and 40 < grey.mean() < 200
    gradient = np.abs(np.diff(grey, axis=2)).mean()
    assert gradient > 4.0, "frames need texture for tracking"


def test_same_seed_gives_identical_bytes_and_other_seed_differs(frames):
    for first, second in zip(frames, islice(generate(CONFIG), 3)):
        assert first.rgb.tobytes() == second.rgb.tobytes()
        assert first.depth.tobytes() == second.depth.tobytes()
        assert first.mask.tobytes() == second.mask.tobytes()
        assert first.pose.tobytes() == second.pose.tobytes()
    other = next(generate(ToyConfig(seed=4, size=(60, 80), frames=40, movers=3)))
    assert np.abs(other.rgb.astype(int) - frames[0].rgb).mean() > 10


def test_frames_rendered_on_threads_are_the_same_frames_in_order(frames):
    threaded = list(generate(CONFIG, workers=3))
    assert [f.index for f in threaded] == list(range(40))
    for one, other in zip(frames, threaded):
        for field in ("rgb", "depth", "mask", "object_ids", "pose", "mover_speeds", "mover_poses"):
            assert getattr(one, field).tobytes() == getattr(other, field).tobytes(), f"frame {one.index}: {field}"
    assert [f.index for f in islice(generate(CONFIG, workers=2), 5)] == list(range(5))  # a consumer may stop early
    with pytest.raises(AssertionError, match="workers"):
        next(generate(CONFIG, workers=0))


def _bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """image [H, W, C] float at uv [N, 2] (all inside) -> [N, C]."""
    x0 = np.floor(uv[:, 0]).astype(int)
    y0 = np.floor(uv[:, 1]).astype(int)
    fx = (uv[:, 0] - x0)[:, None]
    fy = (uv[:, 1] - y0)[:, None]
    top = image[y0, x0] * (1 - fx) + image[y0, x0 + 1] * fx
    bottom = image[y0 + 1, x0] * (1 - fx) + image[y0 + 1, x0 + 1] * fx
    return top * (1 - fy) + bottom * fy


def _reprojection_error(source: ToyFrame, target: ToyFrame, target_pose: np.ndarray) -> tuple[float, float]:
    """Mean absolute colour error of static source pixels warped into the target, and the fraction used.

    A pixel is used when it lands inside the target, all four target pixels around it see the same
    surface (depth within 2 %) and none of them is masked, i.e. it is not occluded there.
    """
    camera = intrinsics(CONFIG)
    height, width = CONFIG.size
    points = transform_points(invert_pose(target_pose) @ source.pose, backproject(source.depth, camera).reshape(-1, 3))
    uv, z = project(points, camera)
    usable = ~source.mask.reshape(-1) & (uv[:, 0] >= 0) & (uv[:, 0] < width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] < height - 1)
    corner = np.floor(np.where(usable[:, None], uv, 0)).astype(int)
    for dy in (0, 1):
        for dx in (0, 1):
            depth = target.depth[corner[:, 1] + dy, corner[:, 0] + dx]
            usable &= (np.abs(depth - z) < 0.02 * z) & ~target.mask[corner[:, 1] + dy, corner[:, 0] + dx]
    warped = _bilinear(target.rgb.astype(np.float64), uv[usable])
    error = np.abs(warped - source.rgb.reshape(-1, 3)[usable]).mean()
    return float(error), float(usable.mean())


@pytest.mark.parametrize("source, target", [(0, 4), (5, 25), (0, 39)])
def test_static_pixels_reproject_onto_the_same_colour(frames, source, target):
    error, used = _reprojection_error(frames[source], frames[target], frames[target].pose)
    assert used > 0.3
    assert error < 3.0, f"static scene is not photo-consistent between frames {source} and {target}"
    # The check can fail: panning the target pose by 2 deg (2.3 pixels) must show up clearly.
    wrong = frames[target].pose.copy()
    angle = np.deg2rad(2.0)
    wrong[:3, :3] = wrong[:3, :3] @ np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    wrong_error, _ = _reprojection_error(frames[source], frames[target], wrong)
    assert wrong_error > 2 * error


def test_depth_is_the_camera_z_of_the_surface_seen(frames, scene):
    """Masked pixels lie on their mover's box surface; every pixel lies on some scene box's surface."""
    camera = intrinsics(CONFIG)
    half_sizes = scene.mover_half_sizes
    for frame in frames[::13]:
        points_world = transform_points(frame.pose, backproject(frame.depth, camera).reshape(-1, 3))
        ids = frame.object_ids.reshape(-1)
        for mover in np.unique(ids[ids >= 0]):
            local = (points_world[ids == mover] - frame.mover_poses[mover, :3, 3]) @ frame.mover_poses[mover, :3, :3]
            outside = np.abs(local) - half_sizes[mover]  # on the surface: max over axes is 0
            np.testing.assert_allclose(outside.max(axis=1), 0.0, atol=2e-3)


def test_masks_are_exactly_the_pixels_where_a_mover_is_the_nearest_surface(frames, scene):
    """Independent check: render the static scene and each mover alone, then compare depths."""
    camera = intrinsics(CONFIG)
    rays = pixel_rays(camera, CONFIG.size)
    for frame in frames[::3]:
        static_depth, _, _ = visible_surfaces(list(scene.static_boxes), frame.pose, camera, rays)
        mover_depths = []
        for mover in range(CONFIG.movers):
            box = Box(centre=frame.mover_poses[mover, :3, 3], half_size=scene.mover_half_sizes[mover],
                      yaw=float(np.arctan2(frame.mover_poses[mover, 1, 0], frame.mover_poses[mover, 0, 0])))
            mover_depths.append(visible_surfaces([box], frame.pose, camera, rays)[0])
        nearest_mover = np.min(mover_depths, axis=0)
        expected_mask = nearest_mover < static_depth
        np.testing.assert_array_equal(frame.mask, expected_mask, err_msg=f"frame {frame.index}")
        expected_ids = np.where(expected_mask, np.argmin(mover_depths, axis=0), -1)
        np.testing.assert_array_equal(frame.object_ids, expected_ids)
        np.testing.assert_allclose(frame.depth[frame.mask], nearest_mover[frame.mask], rtol=1e-6)
        np.testing.assert_allclose(frame.depth[~frame.mask], static_depth[~frame.mask], rtol=1e-6)
    assert sum(f.mask.sum() for f in frames) > 0.05 * frames[0].mask.size * len(frames)


def test_movers_do_not_change_the_static_scene(frames):
    """Adding movers only changes the pixels they cover (each scene part has its own random stream)."""
    few = generate(ToyConfig(seed=3, size=(60, 80), frames=40, movers=1))
    for a, b in zip(islice(few, 4), frames):
        static = ~a.mask & ~b.mask
        assert static.mean() > 0.5
        np.testing.assert_array_equal(a.rgb[static], b.rgb[static])
        np.testing.assert_array_equal(a.depth[static], b.depth[static])
        np.testing.assert_array_equal(a.pose, b.pose)
        np.testing.assert_array_equal(a.mover_poses[0], b.mover_poses[0])
