"""Decoding, resizing and undistortion of frames, depth and masks."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.geometry import project
from ggd_flow.io.camera import KNOWN_CAMERAS, CameraModel
from ggd_flow.io.images import FrameRectifier, read_color_image, read_depth_png, read_mask_png, target_size

PINHOLE = CameraModel(520.0, 515.0, 318.3, 241.7, (), 640, 480, "test")


def _blob_image(centre_uv: np.ndarray, size=(480, 640), sigma=3.0) -> np.ndarray:
    """[H, W, 3] uint8 with a Gaussian spot centred at the (sub-pixel) point (u, v)."""
    v, u = np.mgrid[0 : size[0], 0 : size[1]].astype(np.float64)
    spot = np.exp(-((u - centre_uv[0]) ** 2 + (v - centre_uv[1]) ** 2) / (2 * sigma**2))
    return np.repeat((255 * spot).round().astype(np.uint8)[..., None], 3, axis=2)


def _centroid(image: np.ndarray) -> np.ndarray:
    weight = image[..., 0].astype(np.float64)
    v, u = np.mgrid[0 : image.shape[0], 0 : image.shape[1]]
    return np.array([(weight * u).sum(), (weight * v).sum()]) / weight.sum()


def test_target_size():
    assert target_size((480, 640), 320) == (240, 320)
    assert target_size((480, 854), 320) == (180, 320)
    assert target_size((480, 640), (384, 512)) == (384, 512)
    assert target_size((480, 640), None) == (480, 640)
    assert target_size((240, 320), 512) == (240, 320)  # the long-side form never enlarges


@pytest.mark.parametrize("out_size", [(240, 320), (384, 512), (180, 333), (960, 1280)])
def test_resize_keeps_projection_consistent(out_size):
    """A 3D point projects, through the stored K, where its image spot lands after resizing."""
    point = np.array([0.21, -0.13, 1.7])
    uv, _ = project(point, PINHOLE.intrinsics())
    rectifier = FrameRectifier(PINHOLE, out_size)
    resized = rectifier.color(_blob_image(uv))
    assert resized.shape == out_size + (3,) and resized.dtype == np.uint8
    expected, _ = project(point, rectifier.intrinsics)
    np.testing.assert_allclose(_centroid(resized), expected, atol=0.05)


def test_undistortion_moves_points_to_their_pinhole_projection():
    camera = KNOWN_CAMERAS["freiburg1"]
    point = np.array([[0.6, -0.4, 1.5]])  # off-axis, where distortion is strong
    distorted_uv = cv2.projectPoints(point, np.zeros(3), np.zeros(3), camera.intrinsics(), np.array(camera.distortion))[0][0, 0]
    pinhole_uv, _ = project(point[0], camera.intrinsics())
    assert np.linalg.norm(distorted_uv - pinhole_uv) > 5  # the case is not trivial
    rectifier = FrameRectifier(camera, (240, 320))
    stored = rectifier.color(_blob_image(distorted_uv, sigma=2.0))
    expected, _ = project(point[0], rectifier.intrinsics)
    np.testing.assert_allclose(_centroid(stored), expected, atol=0.25)


def _undistort_reference(image: np.ndarray, camera: CameraModel, out_k: np.ndarray) -> np.ndarray:
    """Plain numpy undistortion: each output pixel (pinhole ``out_k``) samples (bilinearly) the input at its distorted position."""
    k1, k2, p1, p2, k3 = camera.distortion
    h, w = image.shape[:2]
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    x, y = (u - out_k[0, 2]) / out_k[0, 0], (v - out_k[1, 2]) / out_k[1, 1]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    su, sv = camera.fx * xd + camera.cx, camera.fy * yd + camera.cy
    u0, v0 = np.floor(su).astype(int), np.floor(sv).astype(int)
    inside = (u0 >= 0) & (v0 >= 0) & (u0 < w - 1) & (v0 < h - 1)
    u0, v0 = np.clip(u0, 0, w - 2), np.clip(v0, 0, h - 2)
    fu, fv = (su - u0)[..., None], (sv - v0)[..., None]
    img = image.astype(np.float64)
    out = (img[v0, u0] * (1 - fu) * (1 - fv) + img[v0, u0 + 1] * fu * (1 - fv) + img[v0 + 1, u0] * (1 - fu) * fv + img[v0 + 1, u0 + 1] * fu * fv)
    return np.where(inside[..., None], out, 0.0), inside


def test_undistortion_matches_numpy_reference():
    camera = KNOWN_CAMERAS["freiburg2"]
    rng = np.random.default_rng(1)
    # A smooth random image, so that bilinear sampling differences stay small.
    image = cv2.GaussianBlur(rng.integers(0, 256, (480, 640, 3)).astype(np.uint8), (0, 0), 3)
    rectifier = FrameRectifier(camera, (480, 640))
    ours = rectifier.color(image).astype(np.float64)
    reference, inside = _undistort_reference(image, camera, rectifier.intrinsics)
    inner = inside.copy()
    inner[:2] = inner[-2:] = False
    inner[:, :2] = inner[:, -2:] = False
    difference = np.abs(ours - reference)[inner]
    assert difference.mean() < 0.5 and difference.max() <= 2.0


@pytest.mark.parametrize("name", ["freiburg1", "freiburg2"])
def test_undistorted_frames_have_no_invalid_border(name):
    """Every stored pixel has image data: the undistorted view is cropped to the valid region."""
    camera = KNOWN_CAMERAS[name]
    rectifier = FrameRectifier(camera, (240, 320))
    stored = rectifier.color(np.full((480, 640, 3), 200, np.uint8))
    assert stored.min() > 0, f"{int((stored == 0).any(axis=2).sum())} pixels without data"
    assert not np.allclose(rectifier.undistorted_intrinsics, camera.intrinsics())  # the crop zooms in
    no_distortion = FrameRectifier(dataclasses.replace(camera, distortion=(0.0,) * 5), (240, 320))
    np.testing.assert_allclose(no_distortion.undistorted_intrinsics, camera.intrinsics())


def test_nearest_never_invents_depth_or_mask_values():
    camera = KNOWN_CAMERAS["freiburg1"]
    depth = np.where(np.arange(640)[None, :] < 320, 1.0, 4.0).astype(np.float32) * np.ones((480, 1), np.float32)
    depth[:, 600:] = 0.0
    rectifier = FrameRectifier(camera, (240, 320))
    stored = rectifier.nearest(depth)
    assert stored.shape == (240, 320) and stored.dtype == np.float32
    assert set(np.unique(stored)) <= {0.0, 1.0, 4.0}
    mask = np.zeros((480, 640), bool)
    mask[100:200, 300:400] = True
    stored_mask = rectifier.nearest(mask)
    assert stored_mask.dtype == np.bool_ and 0 < stored_mask.sum() < mask.sum()


def test_tiny_resolution_is_a_catalog_error():
    with pytest.raises(CatalogError, match="ingest.resolution"):
        FrameRectifier(PINHOLE, target_size((480, 640), 6))


def test_readers_and_their_errors(tmp_path):
    rgb = np.zeros((8, 10, 3), np.uint8)
    rgb[..., 0] = 200  # red in RGB order
    cv2.imwrite(str(tmp_path / "a.png"), rgb[..., ::-1])
    assert read_color_image(tmp_path / "a.png")[0, 0].tolist() == [200, 0, 0]
    depth = np.full((8, 10), 5000 * 2, np.uint16)
    cv2.imwrite(str(tmp_path / "d.png"), depth)
    np.testing.assert_allclose(read_depth_png(tmp_path / "d.png"), 2.0)
    cv2.imwrite(str(tmp_path / "m.png"), np.where(np.eye(8, 10) > 0, 255, 0).astype(np.uint8))
    assert read_mask_png(tmp_path / "m.png").sum() == 8

    with pytest.raises(InputDataError, match=r"missing\.png does not exist.*skip_bad_frames"):
        read_color_image(tmp_path / "missing.png", frame=3)
    (tmp_path / "corrupt.png").write_bytes(b"\x89PNG not really")
    with pytest.raises(InputDataError, match=r"corrupt\.png cannot be decoded") as info:
        read_color_image(tmp_path / "corrupt.png", frame=4)
    assert info.value.frame == 4
    with pytest.raises(InputDataError, match=r"a\.png is uint8 .* TUM depth is single-channel 16-bit"):
        read_depth_png(tmp_path / "a.png")
