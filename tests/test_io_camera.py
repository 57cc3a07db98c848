"""Camera files, known calibrations, and the Bonn ground-truth convention."""

from __future__ import annotations

import numpy as np
import pytest

from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.io.bonn import BONN_T_M, bonn_camera_poses, nearest_rotation
from ggd_flow.io.camera import KNOWN_CAMERAS, load_camera_file, nominal_camera, resolve_camera


def test_camera_yaml_roundtrip(tmp_path):
    (tmp_path / "camera.yaml").write_text("width: 640\nheight: 480\nfx: 500\nfy: 501\ncx: 320\ncy: 240\ndistortion: [0.1, -0.2, 0, 0, 0.05]\n")
    camera = resolve_camera(None, tmp_path, "seq")
    assert (camera.fx, camera.fy, camera.cx, camera.cy, camera.size) == (500.0, 501.0, 320.0, 240.0, (480, 640))
    assert camera.has_distortion and camera.distortion == (0.1, -0.2, 0.0, 0.0, 0.05)
    np.testing.assert_array_equal(camera.intrinsics(), [[500, 0, 320], [0, 501, 240], [0, 0, 1]])


def test_shared_camera_yaml_is_freiburg2(shared_dir):
    camera = load_camera_file(shared_dir / "data/tum/fr2_desk_20/camera.yaml")
    known = KNOWN_CAMERAS["freiburg2"]
    assert (camera.fx, camera.fy, camera.cx, camera.cy, camera.distortion) == (known.fx, known.fy, known.cx, known.cy, known.distortion)


@pytest.mark.parametrize(
    "content, words",
    [
        ("fx: 500\nfy: 500\ncx: 320\n", r"missing \['cy'\]"),
        ("fx: 500\nfy: 500\ncx: 320\ncy: 240\nskew: 0\n", r"unknown key\(s\) \['skew'\]"),
        ("fx: 500\nfy: 500\ncx: 320\ncy: 240\ndistortion: [0.1, 0.2, 0.3]\n", "distortion has 3 coefficients"),
        ("fx: 500\nfy: 500\ncx: 320\ncy: 240\nwidth: 640\n", "give both width and height"),
        ("fx: [500\n", "not valid YAML"),
        ("fx: abc\nfy: 500\ncx: 320\ncy: 240\n", "must be numbers"),
    ],
)
def test_bad_camera_files_name_the_file(tmp_path, content, words):
    path = tmp_path / "camera.yaml"
    path.write_text(content)
    with pytest.raises(InputDataError, match=words) as info:
        load_camera_file(path)
    assert str(path) in str(info.value)


def test_camera_resolution_order(tmp_path):
    assert resolve_camera("freiburg3", tmp_path, "s") is KNOWN_CAMERAS["freiburg3"]
    assert resolve_camera(None, tmp_path, "s", default="bonn") is KNOWN_CAMERAS["bonn"]
    assert resolve_camera(None, tmp_path, "s") is None
    (tmp_path / "other.yaml").write_text("fx: 1\nfy: 1\ncx: 0\ncy: 0\n")
    assert resolve_camera(str(tmp_path / "other.yaml"), tmp_path / "elsewhere", "s").fx == 1.0
    with pytest.raises(CatalogError, match=r"sequence 's': camera 'freiburg9' is neither a known camera \(bonn, freiburg1, freiburg2, freiburg3\)"):
        resolve_camera("freiburg9", tmp_path, "s")


def test_nominal_camera_centre():
    camera = nominal_camera(480, 854)
    assert camera.fx == 854.0 and camera.cx == 426.5 and camera.cy == 239.5 and not camera.has_distortion


def test_bonn_convention_hand_check():
    """Marker translated by t with no rotation: the camera sits at T_ros t (x -> -x, y <-> z) plus
    the marker-to-camera offset, with T_m's (orthonormalised) rotation."""
    marker = np.eye(4)[None].repeat(2, axis=0)
    marker[1, :3, 3] = [1.0, 2.0, 3.0]
    camera = bonn_camera_poses(marker)
    np.testing.assert_allclose(camera[0, :3, 3], BONN_T_M[:3, 3], atol=1e-12)
    np.testing.assert_allclose(camera[1, :3, 3], np.array([-1.0, 3.0, 2.0]) + BONN_T_M[:3, 3], atol=1e-12)
    rotation = camera[0, :3, :3]
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    # The published block is close to a rotation: projecting it moves it only a little.
    assert np.abs(rotation - BONN_T_M[:3, :3]).max() < 0.1
    np.testing.assert_allclose(camera[0, 3], [0, 0, 0, 1])


def test_nearest_rotation_keeps_rotations_and_fixes_reflections():
    angle = 0.3
    rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    np.testing.assert_allclose(nearest_rotation(rot), rot, atol=1e-12)
    assert np.linalg.det(nearest_rotation(np.diag([1.0, 1.0, -1.0]))) == pytest.approx(1.0)
