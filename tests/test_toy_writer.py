"""Writing toy sequences in the TUM layout: files, encodings, stamp, atomic replacement."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml

from ggd_flow.errors import InputDataError
from ggd_flow.geometry import TUM_DEPTH_SCALE, pose_from_tum
from ggd_flow.io import toy_writer
from ggd_flow.io.toy_writer import depth_to_tum_png, is_current, read_stamp, write_toy_sequence
from ggd_flow.toy import ToyConfig, generate, intrinsics

CONFIG = ToyConfig(seed=5, size=(36, 48), frames=5, movers=2)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    out = tmp_path_factory.mktemp("toy") / "toy_small"
    assert write_toy_sequence(out, CONFIG) == out
    return out, list(generate(CONFIG))


def _list(path):
    return [line.split() for line in path.read_text().splitlines() if line and not line.startswith("#")]


def test_layout_lists_and_names_match_tum(written):
    out, frames = written
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["rgb", "depth", "masks", "instances", "rgb.txt", "depth.txt", "groundtruth.txt", "camera.yaml", "movers.csv", "toy.json"])
    names = [f"{f.timestamp:.6f}.png" for f in frames]
    assert _list(out / "rgb.txt") == [[f"{f.timestamp:.6f}", f"rgb/{n}"] for f, n in zip(frames, names)]
    assert _list(out / "depth.txt") == [[f"{f.timestamp:.6f}", f"depth/{n}"] for f, n in zip(frames, names)]
    for sub in ("rgb", "depth", "masks", "instances"):
        assert sorted(p.name for p in (out / sub).iterdir()) == sorted(names)
    assert not list(out.parent.glob(".toy_small.*")), "no temporary folder left behind"


def test_images_depth_and_masks_round_trip(written):
    out, frames = written
    for frame in frames:
        name = f"{frame.timestamp:.6f}.png"
        rgb = cv2.imread(str(out / "rgb" / name), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(rgb[:, :, ::-1], frame.rgb)
        depth = cv2.imread(str(out / "depth" / name), cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16 and depth.shape == frame.depth.shape
        np.testing.assert_allclose(depth / TUM_DEPTH_SCALE, frame.depth, atol=0.5 / TUM_DEPTH_SCALE + 1e-6)
        mask = cv2.imread(str(out / "masks" / name), cv2.IMREAD_UNCHANGED)
        assert mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255}
        np.testing.assert_array_equal(mask == 255, frame.mask)
        instances = cv2.imread(str(out / "instances" / name), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(instances.astype(int) - 1, frame.object_ids)
    assert any(f.mask.any() for f in frames)


def test_groundtruth_camera_and_movers_files(written):
    out, frames = written
    rows = np.array(_list(out / "groundtruth.txt"), dtype=np.float64)
    np.testing.assert_allclose(rows[:, 0], [f.timestamp for f in frames])
    np.testing.assert_allclose(pose_from_tum(rows[:, 1:]), np.stack([f.pose for f in frames]), atol=1e-8)
    camera = yaml.safe_load((out / "camera.yaml").read_text())
    assert (camera["width"], camera["height"]) == (48, 36) and camera["distortion"] == [0.0] * 5
    k = intrinsics(CONFIG)
    np.testing.assert_allclose([camera["fx"], camera["fy"], camera["cx"], camera["cy"]],
                               [k[0, 0], k[1, 1], k[0, 2], k[1, 2]], rtol=1e-9)
    movers = (out / "movers.csv").read_text().splitlines()
    assert movers[0] == "frame,timestamp,mover,moving,speed_mps,visible_pixels,x,y,z,yaw_rad"
    assert len(movers) == 1 + CONFIG.frames * CONFIG.movers
    last = movers[-1].split(",")
    assert int(last[0]) == 4 and int(last[2]) == 1
    assert int(last[5]) == np.count_nonzero(frames[-1].object_ids == 1)
    assert float(last[4]) == pytest.approx(frames[-1].mover_speeds[1], abs=1e-6)


def test_camera_yaml_has_the_form_of_the_real_tum_excerpt(written, shared_dir):
    out, _ = written
    real = yaml.safe_load((shared_dir / "data" / "tum" / "fr2_desk_20" / "camera.yaml").read_text())
    ours = yaml.safe_load((out / "camera.yaml").read_text())
    assert set(ours) == set(real)
    assert {k: type(v) for k, v in ours.items()} == {k: type(v) for k, v in real.items()}
    assert len(ours["distortion"]) == len(real["distortion"])
    real_header = (shared_dir / "data" / "tum" / "fr2_desk_20" / "rgb.txt").read_text().splitlines()[-1].split()
    assert _list(out / "rgb.txt")[0][1].startswith("rgb/") and real_header[1].startswith("rgb/")


def test_stamp_identifies_the_config(written):
    out, _ = written
    assert read_stamp(out)["config"]["size"] == [36, 48]
    assert json.loads((out / "toy.json").read_text())["generator"] == "ggd_flow.toy"
    assert is_current(out, CONFIG)
    assert not is_current(out, ToyConfig(seed=6, size=(36, 48), frames=5, movers=2))
    assert not is_current(out.parent / "missing", CONFIG)


def test_depth_encoding_uses_5000_per_metre_and_zero_for_unknown():
    depth = np.array([[1.0, 2.5, 0.0, -1.0], [np.nan, np.inf, 13.0, 14.0]], np.float32)
    np.testing.assert_array_equal(depth_to_tum_png(depth), [[5000, 12500, 0, 0], [0, 0, 65000, 0]])
    assert depth_to_tum_png(depth).dtype == np.uint16


def test_rewrite_replaces_an_older_toy_sequence(tmp_path):
    out = tmp_path / "seq"
    write_toy_sequence(out, ToyConfig(seed=1, size=(24, 32), frames=3, movers=1))
    newer = ToyConfig(seed=2, size=(24, 32), frames=2, movers=1)
    write_toy_sequence(out, newer)
    assert is_current(out, newer)
    assert len(list((out / "rgb").iterdir())) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq"]


def test_interrupted_write_leaves_no_complete_looking_folder(tmp_path, monkeypatch):
    def failing_generate(config, **options):
        for frame in generate(config, **options):
            if frame.index == 2:
                raise KeyboardInterrupt
            yield frame

    monkeypatch.setattr(toy_writer, "generate", failing_generate)
    fresh = tmp_path / "fresh"
    with pytest.raises(KeyboardInterrupt):
        write_toy_sequence(fresh, ToyConfig(size=(24, 32), frames=4, movers=1))
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    old = ToyConfig(seed=1, size=(24, 32), frames=3, movers=1)
    existing = tmp_path / "existing"
    write_toy_sequence(existing, old)
    monkeypatch.setattr(toy_writer, "generate", failing_generate)
    with pytest.raises(KeyboardInterrupt):
        write_toy_sequence(existing, ToyConfig(seed=9, size=(24, 32), frames=4, movers=1))
    assert is_current(existing, old), "the previous complete sequence survives a failed rewrite"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["existing"]


def test_refuses_to_overwrite_a_folder_that_is_not_a_toy_sequence(tmp_path):
    other = tmp_path / "photos"
    other.mkdir()
    (other / "holiday.jpg").write_bytes(b"not mine")
    with pytest.raises(InputDataError, match=r"photos exists and is not a toy sequence folder.*remove it"):
        write_toy_sequence(other, ToyConfig(size=(24, 32), frames=2, movers=0))
    assert (other / "holiday.jpg").read_bytes() == b"not mine"
    empty = tmp_path / "empty"
    empty.mkdir()
    assert is_current(write_toy_sequence(empty, ToyConfig(size=(24, 32), frames=2, movers=0)),
                      ToyConfig(size=(24, 32), frames=2, movers=0))
