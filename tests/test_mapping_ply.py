"""3D Gaussian Splatting PLY: round trip, the exact standard header, N = 0, refusals, crash safety."""

from __future__ import annotations

import os

import numpy as np
import pytest

from ggd_flow.errors import InputDataError
from ggd_flow.mapping import ply
from ggd_flow.mapping.ply import SH_C0, read_gaussian_ply, write_gaussian_ply

# The property list of the original implementation's save_ply, spelled out here independently.
STANDARD_NAMES = (
    ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    + [f"f_rest_{i}" for i in range(45)]
    + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
)


def _gaussians(count: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    quats = rng.normal(size=(count, 4))
    return {
        "means": rng.normal(scale=3.0, size=(count, 3)),
        "colors_rgb": rng.uniform(0, 1, size=(count, 3)),
        "opacities": rng.uniform(0.01, 0.99, size=count),
        "scales": np.exp(rng.uniform(-6, 0, size=(count, 3))),
        "quats": quats,
    }


def _expected_header(count: int) -> bytes:
    text = "ply\nformat binary_little_endian 1.0\n" + f"element vertex {count}\n"
    text += "".join(f"property float {name}\n" for name in STANDARD_NAMES) + "end_header\n"
    return text.encode("ascii")


def test_round_trip_every_property(tmp_path):
    g = _gaussians(50)
    g["opacities"][:2] = [1e-6, 1 - 1e-6]  # extremes of the logit
    g["colors_rgb"][0] = [0.0, 1.0, 0.5]
    path = tmp_path / "map" / "point_cloud.ply"
    write_gaussian_ply(path, **g)
    back = read_gaussian_ply(path)
    assert set(back) == {"means", "colors_rgb", "opacities", "scales", "quats"}
    assert all(back[key].dtype == np.float32 for key in back)
    np.testing.assert_allclose(back["means"], g["means"], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(back["colors_rgb"], g["colors_rgb"], atol=1e-6)
    np.testing.assert_allclose(back["opacities"], g["opacities"], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(back["scales"], g["scales"], rtol=1e-5)
    unit = g["quats"] / np.linalg.norm(g["quats"], axis=1, keepdims=True)
    np.testing.assert_allclose(back["quats"], unit, atol=1e-6)


def test_raw_values_are_the_standard_encoding(tmp_path):
    g = _gaussians(7, seed=1)
    path = tmp_path / "point_cloud.ply"
    write_gaussian_ply(path, **g)
    data = path.read_bytes()
    header = _expected_header(7)
    assert data[: len(header)] == header  # the header, byte for byte
    table = np.frombuffer(data[len(header):], dtype="<f4").reshape(7, len(STANDARD_NAMES))
    column = {name: i for i, name in enumerate(STANDARD_NAMES)}
    np.testing.assert_allclose(table[:, 0:3], g["means"], rtol=1e-6)
    assert np.all(table[:, [column["nx"], column["ny"], column["nz"]]] == 0)
    np.testing.assert_allclose(table[:, 6:9], (g["colors_rgb"] - 0.5) / SH_C0, rtol=1e-6, atol=1e-6)
    assert np.all(table[:, column["f_rest_0"]:column["f_rest_44"] + 1] == 0)
    o = g["opacities"]
    np.testing.assert_allclose(table[:, column["opacity"]], np.log(o / (1 - o)), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(table[:, column["scale_0"]:column["scale_2"] + 1], np.log(g["scales"]), rtol=1e-6)
    rot = table[:, column["rot_0"]:column["rot_3"] + 1]
    np.testing.assert_allclose(np.linalg.norm(rot, axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(rot, g["quats"] / np.linalg.norm(g["quats"], axis=1, keepdims=True), atol=1e-6)
    assert SH_C0 == pytest.approx(0.5 / np.sqrt(np.pi), abs=1e-16)


def test_zero_gaussians(tmp_path):
    path = tmp_path / "empty.ply"
    write_gaussian_ply(path, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4)))
    assert path.read_bytes() == _expected_header(0)
    back = read_gaussian_ply(path)
    assert back["means"].shape == (0, 3) and back["opacities"].shape == (0,) and back["quats"].shape == (0, 4)


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("opacities", lambda g: np.where(np.arange(4) == 1, np.nan, g["opacities"]), "NaN"),
        ("opacities", lambda g: np.ones(4), r"\(0, 1\)"),
        ("opacities", lambda g: np.zeros(4), r"\(0, 1\)"),
        ("opacities", lambda g: g["opacities"][:, None], r"\[4\]"),
        ("means", lambda g: g["means"][:, :2], r"\[N, 3\]"),
        ("means", lambda g: np.full((4, 3), np.inf), "infinite"),
        ("colors_rgb", lambda g: g["colors_rgb"][:3], r"\[4, 3\]"),
        ("colors_rgb", lambda g: g["colors_rgb"] + 1.5, r"\[0, 1\]"),
        ("scales", lambda g: -g["scales"], "> 0"),
        ("scales", lambda g: g["scales"].T, r"\[4, 3\]"),
        ("quats", lambda g: np.zeros((4, 4)), "norm"),
        ("quats", lambda g: g["quats"][:, :3], r"\[4, 4\]"),
    ],
)
def test_bad_inputs_refused(tmp_path, key, value, message):
    g = _gaussians(4)
    g[key] = value(g)
    path = tmp_path / "bad.ply"
    with pytest.raises(ValueError, match=message):
        write_gaussian_ply(path, **g)
    assert not path.exists()
    assert list(tmp_path.iterdir()) == []


def test_crash_safe_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "point_cloud.ply"
    write_gaussian_ply(path, **_gaussians(3))
    before = path.read_bytes()

    def broken_header(count):
        raise OSError("disk full")

    monkeypatch.setattr(ply, "gaussian_ply_header", broken_header)
    with pytest.raises(OSError, match="disk full"):
        write_gaussian_ply(path, **_gaussians(6, seed=3))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["point_cloud.ply"]  # no temporary left behind


def test_overwrite_replaces(tmp_path):
    path = tmp_path / "point_cloud.ply"
    write_gaussian_ply(path, **_gaussians(3))
    write_gaussian_ply(str(path), **_gaussians(8, seed=4))
    assert read_gaussian_ply(path)["means"].shape == (8, 3)
    assert not any(name.startswith(".") for name in os.listdir(tmp_path))


def test_reader_refuses_bad_files(tmp_path):
    good = tmp_path / "good.ply"
    write_gaussian_ply(good, **_gaussians(3))
    data = good.read_bytes()

    truncated = tmp_path / "truncated.ply"
    truncated.write_bytes(data[:-4])
    with pytest.raises(InputDataError, match="truncated"):
        read_gaussian_ply(truncated)

    ascii_file = tmp_path / "ascii.ply"
    ascii_file.write_bytes(data.replace(b"binary_little_endian", b"ascii", 1))
    with pytest.raises(InputDataError, match="format"):
        read_gaussian_ply(ascii_file)

    double = tmp_path / "double.ply"
    double.write_bytes(data.replace(b"property float x\n", b"property double x\n", 1))
    with pytest.raises(InputDataError, match="float"):
        read_gaussian_ply(double)

    not_ply = tmp_path / "not.ply"
    not_ply.write_bytes(b"\x00\x01" * 100)
    with pytest.raises(InputDataError):
        read_gaussian_ply(not_ply)

    with pytest.raises(InputDataError, match="cannot open"):
        read_gaussian_ply(tmp_path / "missing.ply")


def test_reader_accepts_other_order_and_degree(tmp_path):
    # A degree-0 file from another writer: no f_rest, properties reordered, a comment line.
    names = ["rot_0", "rot_1", "rot_2", "rot_3", "x", "y", "z", "opacity", "f_dc_0", "f_dc_1", "f_dc_2", "scale_0", "scale_1", "scale_2"]
    header = "ply\nformat binary_little_endian 1.0\ncomment from elsewhere\nelement vertex 1\n"
    header += "".join(f"property float {n}\n" for n in names) + "end_header\n"
    values = np.array([[2, 0, 0, 0, 1, 2, 3, 0, 0, 1, -1, 0, np.log(2), -1]], dtype="<f4")
    path = tmp_path / "other.ply"
    path.write_bytes(header.encode("ascii") + values.tobytes())
    back = read_gaussian_ply(path)
    np.testing.assert_allclose(back["quats"], [[1, 0, 0, 0]])
    np.testing.assert_allclose(back["means"], [[1, 2, 3]])
    np.testing.assert_allclose(back["opacities"], [0.5])
    np.testing.assert_allclose(back["colors_rgb"], [[0.5, 0.5 + SH_C0, 0.5 - SH_C0]], rtol=1e-6)
    np.testing.assert_allclose(back["scales"], [[1, 2, np.exp(-1)]], rtol=1e-6)
