"""Ray casting and texturing of the toy renderer against plain reference implementations."""

from __future__ import annotations

import numpy as np
import pytest

from ggd_flow.toy import ToyConfig, intrinsics
from ggd_flow.toy.raycast import Box, intersect_box, intersect_box_reference
from ggd_flow.toy.render import pixel_rays, visible_surfaces
from ggd_flow.toy.scene import build_scene, camera_trajectory
from ggd_flow.toy.textures import make_texture, sample_texture


def _pose_looking_at(rng: np.random.Generator, eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera-to-world pose at ``eye`` whose optical axis points at ``target``, with a random roll."""
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, rng.normal(size=3))
    right /= np.linalg.norm(right)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([right, np.cross(forward, right), forward], axis=1)
    pose[:3, 3] = eye
    return pose


@pytest.mark.parametrize("inside, pitch", [(False, 0.0), (True, 0.0), (False, 0.3)])
def test_slab_test_matches_per_face_reference(inside, pitch):
    rng = np.random.default_rng(7)
    box = Box(centre=np.array([0.3, 2.0, 0.8]), half_size=np.array([0.6, 0.4, 0.8]), yaw=0.7, inside=inside, pitch=pitch)
    eye = box.centre + (np.array([0.1, -0.2, 0.1]) if inside else np.array([0.9, -3.0, 1.9]))
    pose = _pose_looking_at(rng, eye, box.centre + rng.normal(scale=0.3, size=3))
    dirs = np.concatenate([rng.normal(scale=0.4, size=(400, 2)), np.ones((400, 1))], axis=1).astype(np.float32)
    depth, face = intersect_box(box, pose, dirs)
    ref_depth, ref_face = intersect_box_reference(box, pose, dirs)
    np.testing.assert_array_equal(face, ref_face)
    hit = face >= 0
    assert (hit.all() if inside else 0.2 < hit.mean() < 0.9)
    assert len(np.unique(face[hit])) >= 3
    np.testing.assert_allclose(depth[hit], ref_depth[hit], rtol=1e-4)
    assert np.all(np.isinf(depth[~hit]))


def test_pitch_tilts_the_box_about_its_own_y_axis_after_the_yaw():
    box = Box(centre=np.zeros(3), half_size=np.ones(3), yaw=0.3, pitch=0.4)
    np.testing.assert_allclose(box.rotation @ box.rotation.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(box.rotation[:, 1], Box(centre=np.zeros(3), half_size=np.ones(3), yaw=0.3).rotation[:, 1])
    # the box's z axis leans along its heading (cos yaw, sin yaw) by the pitch
    np.testing.assert_allclose(box.rotation[:, 2], [np.sin(0.4) * np.cos(0.3), np.sin(0.4) * np.sin(0.3), np.cos(0.4)])


def test_visible_surfaces_with_culling_matches_brute_force_reference():
    config = ToyConfig(seed=4, size=(24, 32), frames=2, movers=0)
    scene = build_scene(config)
    pose = camera_trajectory(config)[1]
    camera = intrinsics(config)
    rays = pixel_rays(camera, config.size)
    boxes = list(scene.static_boxes) + [Box(centre=np.array([0.0, 2.0, 0.8]), half_size=np.array([0.2, 0.3, 0.8]), yaw=0.4)]
    depth, box_index, face = visible_surfaces(boxes, pose, camera, rays)
    per_box = [intersect_box_reference(box, pose, rays.reshape(-1, 3)) for box in boxes]
    ref_depth = np.stack([d for d, _ in per_box])  # [B, H*W]
    ref_index = ref_depth.argmin(axis=0)
    ref_face = np.stack([f for _, f in per_box])[ref_index, np.arange(ref_index.size)]
    np.testing.assert_array_equal(box_index.reshape(-1), ref_index)
    np.testing.assert_array_equal(face.reshape(-1), ref_face)
    np.testing.assert_allclose(depth.reshape(-1), ref_depth.min(axis=0), rtol=1e-4)
    assert len(np.unique(box_index)) >= 4, "the test view should see several boxes"


def test_pixel_rays_go_through_pixel_centres():
    config = ToyConfig(size=(30, 40))
    camera = intrinsics(config)
    rays = pixel_rays(camera, config.size)
    assert rays.shape == (30, 40, 3) and rays.dtype == np.float32
    projected = rays @ camera.T
    v, u = np.mgrid[0:30, 0:40]
    np.testing.assert_allclose(projected[..., 0], u, atol=1e-4)
    np.testing.assert_allclose(projected[..., 1], v, atol=1e-4)
    assert camera[0, 2] == pytest.approx(19.5) and camera[1, 2] == pytest.approx(14.5)


def _bilinear_reference(image: np.ndarray, column: float, row: float) -> np.ndarray:
    """One bilinear sample with mirrored tiling, written out loop-free for a single point."""
    height, width = image.shape[:2]

    def mirror(i: int, n: int) -> int:
        i %= 2 * n
        return i if i < n else 2 * n - 1 - i

    x, y = column - 0.5, row - 0.5
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    fx, fy = x - x0, y - y0
    value = np.zeros(3)
    for dy, wy in ((0, 1 - fy), (1, fy)):
        for dx, wx in ((0, 1 - fx), (1, fx)):
            value += wy * wx * image[mirror(y0 + dy, height), mirror(x0 + dx, width)]
    return value


def test_texture_sampling_matches_reference_on_level_zero_and_blends_levels():
    rng = np.random.default_rng(0)
    albedo = rng.uniform(size=(16, 16, 3)).astype(np.float32)
    texture = make_texture(albedo, texel_m=0.01)
    assert [level.shape[0] for level in texture.levels] == [16, 8, 4]
    coords = rng.uniform(-0.3, 0.5, size=(50, 2))  # metres, beyond the tile on both sides
    fine = sample_texture(texture, coords, np.full(50, 0.005))  # pixels smaller than texels: level 0
    expected = np.array([_bilinear_reference(albedo, c / 0.01, r / 0.01) for c, r in coords])
    np.testing.assert_allclose(fine, expected, atol=1e-5)
    halfway = sample_texture(texture, coords, np.full(50, 0.01 * 2 ** 0.5))  # level 0.5
    level1 = np.array([_bilinear_reference(texture.levels[1], c / 0.02, r / 0.02) for c, r in coords])
    np.testing.assert_allclose(halfway, (expected + level1) / 2, atol=1e-5)
    coarse = sample_texture(texture, coords, np.full(50, 100.0))  # far beyond the top level
    level2 = np.array([_bilinear_reference(texture.levels[2], c / 0.04, r / 0.04) for c, r in coords])
    np.testing.assert_allclose(coarse, level2, atol=1e-5)
    assert np.allclose(texture.levels[2].mean(axis=(0, 1)), albedo.mean(axis=(0, 1)), atol=1e-5)
