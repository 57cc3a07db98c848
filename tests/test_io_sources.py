"""Readers of image folders, videos, Wild-SLAM and the catalog-entry checks."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.io.sources import open_source, raw_files
from ggd_flow.io.spec import IngestConfig, SequenceSpec

CAMERA_YAML = "fx: 50\nfy: 50\ncx: 31.5\ncy: 23.5\n"


def _spec(**entry) -> SequenceSpec:
    return SequenceSpec.from_entry(entry, "s")


def _write_images(folder: Path, names: list[str], size=(48, 64)) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for i, name in enumerate(names):
        cv2.imwrite(str(folder / name), np.full(size + (3,), 20 * i, np.uint8))


def test_image_folder_timestamps_from_names_or_fps(tmp_path):
    _write_images(tmp_path, ["10.5.png", "9.25.png", "11.0.png"])
    (tmp_path / "camera.yaml").write_text(CAMERA_YAML)
    source = open_source(_spec(source="images", path=str(tmp_path)), 0.02)
    assert source.timestamps().tolist() == [9.25, 10.5, 11.0]
    assert [Path(f.source_file).name for f in source.frames] == ["9.25.png", "10.5.png", "11.0.png"]
    frames = list(source.iter_frames())
    assert frames[0].color.shape == (48, 64, 3) and frames[1].color[0, 0, 0] == 0 and frames[0].color[0, 0, 0] == 20
    assert source.gt_rows is None and not source.has_depth and not source.has_masks


def test_numbered_images_need_fps_and_sort_naturally(tmp_path):
    _write_images(tmp_path, ["frame_10.jpg", "frame_9.jpg", "frame_100.jpg"])
    (tmp_path / "camera.yaml").write_text(CAMERA_YAML)
    with pytest.raises(CatalogError, match=r"not named by timestamp .* add 'fps: <frames per second>'"):
        open_source(_spec(source="images", path=str(tmp_path)), 0.02)
    source = open_source(_spec(source="images", path=str(tmp_path), fps=10), 0.02)
    assert [Path(f.source_file).name for f in source.frames] == ["frame_9.jpg", "frame_10.jpg", "frame_100.jpg"]
    np.testing.assert_allclose(source.timestamps(), [0.0, 0.1, 0.2])


def test_empty_image_folder_and_missing_camera(tmp_path):
    (tmp_path / "camera.yaml").write_text(CAMERA_YAML)
    with pytest.raises(InputDataError, match="holds no images"):
        open_source(_spec(source="images", path=str(tmp_path)), 0.02)
    (tmp_path / "camera.yaml").unlink()
    with pytest.raises(CatalogError, match="unknown camera"):
        open_source(_spec(source="images", path=str(tmp_path)), 0.02)


@pytest.mark.parametrize("fourcc, suffix", [("MJPG", ".avi"), ("mp4v", ".mp4")])
def test_video_frames_and_timestamps(tmp_path, fourcc, suffix):
    path = tmp_path / f"clip{suffix}"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 12.0, (64, 48))
    assert writer.isOpened()
    for i in range(5):
        writer.write(np.full((48, 64, 3), (40 * i, 0, 0), np.uint8))  # BGR: blue grows
    writer.release()
    (tmp_path / "camera.yaml").write_text(CAMERA_YAML)
    source = open_source(_spec(source="video", path=str(path)), 0.02)
    np.testing.assert_allclose(source.timestamps(), np.arange(5) / 12.0)
    frames = list(source.iter_frames())
    assert len(frames) == 5 and all(f.error is None for f in frames)
    blue = [float(f.color[..., 2].mean()) for f in frames]  # RGB order: blue is the last channel
    assert np.all(np.diff(blue) > 20) and max(float(f.color[..., 0].mean()) for f in frames) < 10
    assert source.frames[2].source_file == f"{path}#2"
    assert open_source(_spec(source="video", path=str(path), fps=25), 0.02).timestamps()[1] == pytest.approx(0.04)


def test_bad_video(tmp_path):
    with pytest.raises(InputDataError, match="does not exist"):
        open_source(_spec(source="video", path=str(tmp_path / "none.mp4"), camera="freiburg1"), 0.02)
    (tmp_path / "broken.mp4").write_bytes(b"not a video at all")
    with pytest.raises(InputDataError, match="cannot be opened by OpenCV|no decodable frames"):
        open_source(_spec(source="video", path=str(tmp_path / "broken.mp4"), camera="freiburg1"), 0.02)


def test_wildslam_layouts(tmp_path):
    iphone = tmp_path / "iphone"
    _write_images(iphone / "rgb", ["0.png", "1.png"])
    (iphone / "camera.yaml").write_text(CAMERA_YAML)
    source = open_source(_spec(source="wildslam", path=str(iphone), fps=30), 0.02)
    assert len(source.frames) == 2 and source.gt_rows is None
    mocap = tmp_path / "mocap"
    _write_images(mocap / "rgb", ["1.0.png", "1.1.png"])
    (mocap / "rgb.txt").write_text("1.0 rgb/1.0.png\n1.1 rgb/1.1.png\n")
    (mocap / "groundtruth.txt").write_text("1.0 0 0 0 0 0 0 1\n1.1 1 0 0 0 0 0 1\n")
    (mocap / "camera.yaml").write_text(CAMERA_YAML)
    source = open_source(_spec(source="wildslam", path=str(mocap)), 0.02)
    assert source.gt_rows.shape == (2, 7) and source.timestamps().tolist() == [1.0, 1.1]


def test_tum_camera_from_folder_name(tmp_path):
    folder = tmp_path / "rgbd_dataset_freiburg1_xyz"
    _write_images(folder / "rgb", ["1.0.png"])
    (folder / "rgb.txt").write_text("1.0 rgb/1.0.png\n")
    assert open_source(_spec(source="tum", path=str(folder)), 0.02).camera.name == "freiburg1"


def test_catalog_entry_checks():
    with pytest.raises(CatalogError, match=r"catalog sequence 's': key 'fps' is not used by source 'tum'; allowed keys: camera, path, resolution, source"):
        _spec(source="tum", path="/x", fps=3)
    with pytest.raises(CatalogError, match=r"source 'davis' needs key 'sequence'"):
        _spec(source="davis", path="/x")
    with pytest.raises(CatalogError, match=r"key 'source' is 'kinect'; use one of"):
        _spec(source="kinect", path="/x")
    with pytest.raises(CatalogError, match=r"key 'fps' must be a positive number"):
        _spec(source="video", path="/x.mp4", fps=0)
    assert _spec(source="tum", path="/x", params={"ingest": {}}, description="d").source == "tum"
    assert _spec(source="toy", seed=3, frames=10).toy_options == {"seed": 3, "frames": 10}


def test_ingest_config_and_resolution_override():
    assert IngestConfig.from_params({}) == IngestConfig(320, 0.02, False)
    spec = _spec(source="tum", path="/x", resolution=[384, 512])
    assert IngestConfig.from_params({"resolution": 320}, spec).resolution == (384, 512)
    assert IngestConfig.from_params({"resolution": None}).resolution is None
    with pytest.raises(CatalogError, match=r"params.ingest.assoc_max_dt must be a positive number"):
        IngestConfig.from_params({"assoc_max_dt": -1})
    with pytest.raises(CatalogError, match=r"unknown key\(s\) \['resolutoin'\] in params.ingest"):
        IngestConfig.from_params({"resolutoin": 3})
    with pytest.raises(CatalogError, match=r"skip_bad_frames must be true or false"):
        IngestConfig.from_params({"skip_bad_frames": "yes"})


def test_raw_files_lists_without_parsing(tmp_path):
    _write_images(tmp_path / "rgb", ["1.0.png", "2.0.png"])
    (tmp_path / "rgb.txt").write_text("this is not a valid list file")
    files = raw_files(_spec(source="tum", path=str(tmp_path)))
    assert sorted(p.name for p in files) == ["1.0.png", "2.0.png", "rgb.txt"]
    assert raw_files(_spec(source="tum", path=str(tmp_path / "absent"))) == []
