"""The ``ingest`` stage end to end through the engine, on small synthetic TUM folders and on ../shared data."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import yaml
import zarr

from ggd_flow.engine.catalog import load_catalog
from ggd_flow.engine.parallel import run_sequential
from ggd_flow.engine.runner import Pipeline, StepFailed
from ggd_flow.errors import CatalogError, GGDError
from ggd_flow.geometry import pose_from_tum, rotation_to_quat, scale_intrinsics
from stages.ingest import STAGE

ROOT = Path(__file__).resolve().parents[1]
SIZE = (48, 64)
CAMERA_YAML = "width: 64\nheight: 48\nfx: 60.0\nfy: 61.0\ncx: 31.7\ncy: 23.2\ndistortion: [0.05, -0.02, 0.001, 0.0005, 0.0]\n"


def gt_rows(times: np.ndarray) -> np.ndarray:
    """A smooth camera-to-world trajectory ``[M, 7]`` (tx ty tz qx qy qz qw)."""
    angle = 0.5 * times
    rotations = np.stack([[[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]] for a in angle])
    return np.concatenate([np.stack([0.2 * times, 0.05 * np.sin(times), 1.0 + 0.1 * times], 1), rotation_to_quat(rotations)], 1)


def write_tum_folder(root: Path, frames: int = 6, depth: bool = True, masks: bool = True, gt: bool = True, camera: bool = True) -> np.ndarray:
    """A small TUM-layout sequence (30 Hz rgb, depth 4 ms later, 100 Hz ground truth); returns the rgb timestamps."""
    rng = np.random.default_rng(len(str(root)))
    times = 100.0 + np.arange(frames) / 30.0
    for sub in ("rgb",) + ("depth",) * depth + ("masks",) * masks:
        (root / sub).mkdir(parents=True, exist_ok=True)
    rgb_lines, depth_lines = ["# color images", "# timestamp filename"], ["# depth maps"]
    for i, t in enumerate(times):
        name = f"{t:.6f}.png"
        cv2.imwrite(str(root / "rgb" / name), rng.integers(0, 256, SIZE + (3,), dtype=np.uint8))
        rgb_lines.append(f"{t:.6f} rgb/{name}")
        if depth:
            depth_name = f"{t + 0.004:.6f}.png"
            cv2.imwrite(str(root / "depth" / depth_name), np.full(SIZE, 5000 * (1 + i), np.uint16))
            depth_lines.append(f"{t + 0.004:.6f} depth/{depth_name}")
        if masks:
            mask = np.zeros(SIZE, np.uint8)
            mask[10:30, 5 + 5 * i : 25 + 5 * i] = 255
            cv2.imwrite(str(root / "masks" / name), mask)
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    if depth:
        (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    if gt:
        gt_times = np.arange(times[0] - 0.05, times[-1] + 0.05, 0.01)
        lines = [f"{t:.4f} " + " ".join(f"{v:.9f}" for v in row) for t, row in zip(gt_times, gt_rows(gt_times))]
        (root / "groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(lines) + "\n")
    if camera:
        (root / "camera.yaml").write_text(CAMERA_YAML)
    return times


def make_pipeline(tmp_path: Path, sequences: dict, overrides=()) -> Pipeline:
    extra = tmp_path / "extra.yaml"
    extra.write_text(yaml.safe_dump({"sequences": sequences}))
    catalog = load_catalog([ROOT / "catalog.yaml", extra], list(overrides), tmp_path / "data")
    return Pipeline(catalog, {"ingest": STAGE})


def ingest(tmp_path: Path, sequences: dict, overrides=()) -> tuple[Pipeline, list[dict]]:
    pipeline = make_pipeline(tmp_path, sequences, overrides)
    plan, _ = pipeline.plan(stage="ingest")
    return pipeline, run_sequential(pipeline, plan)


def frames_dir(pipeline: Pipeline, seq: str) -> Path:
    return pipeline.catalog.data_dir / "02_frames" / seq


def test_tum_folder_ingests_frames_depth_masks_and_poses(tmp_path):
    times = write_tum_folder(tmp_path / "raw")
    pipeline, manifests = ingest(tmp_path, {"s": {"source": "tum", "path": str(tmp_path / "raw"), "resolution": 32}})
    out = frames_dir(pipeline, "s")
    frames = zarr.open(str(out / "frames.zarr"), mode="r")
    assert frames.shape == (6, 24, 32, 3) and frames.dtype == np.uint8 and frames.chunks == (1, 24, 32, 3)
    attrs = dict(frames.attrs)
    assert attrs["size"] == [24, 32] and attrs["original_size"] == [48, 64] and attrs["source"] == "tum"
    assert attrs["distortion"] == [0.05, -0.02, 0.001, 0.0005, 0.0]
    # The undistorted view is cropped to where every pixel has data (alpha = 0), so K is the crop's.
    crop_k = cv2.getOptimalNewCameraMatrix(
        np.array([[60.0, 0, 31.7], [0, 61.0, 23.2], [0, 0, 1]]), np.array([0.05, -0.02, 0.001, 0.0005, 0.0]), (64, 48), 0, (64, 48)
    )[0]
    np.testing.assert_allclose(attrs["intrinsics"], scale_intrinsics(crop_k, 0.5, 0.5))

    depth = zarr.open(str(out / "gt_depth.zarr"), mode="r")
    assert depth.shape == (6, 24, 32) and depth.dtype == np.float32
    assert set(np.unique(depth[3])) == {4.0}  # no pixel without a source: the undistorted view is cropped
    masks = zarr.open(str(out / "gt_masks.zarr"), mode="r")
    assert masks.shape == (6, 24, 32) and masks.dtype == np.bool_ and 0 < masks[0].sum() < masks.size / 6

    index = pd.read_parquet(out / "frames.parquet")
    assert index["index"].tolist() == list(range(6)) and index["timestamp"].dtype == np.float64
    np.testing.assert_allclose(index["timestamp"], times)
    assert index["source_file"][0].endswith(f"rgb/{times[0]:.6f}.png")
    poses = pd.read_parquet(out / "gt_poses.parquet")
    assert list(poses.columns) == ["index", "timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw"] and len(poses) == 6
    expected = pose_from_tum(gt_rows(times))
    got = pose_from_tum(poses[["tx", "ty", "tz", "qx", "qy", "qz", "qw"]].to_numpy())
    np.testing.assert_allclose(got, expected, atol=1e-6)  # interpolated between 100 Hz samples of a smooth path
    counts = manifests[0]["counts"]
    assert counts["frames"] == 6 and counts["gt_poses"] == 6 and counts["gt_masks"] == 6 and counts["skipped"] == []


def test_second_run_is_a_noop_and_source_change_reruns(tmp_path):
    write_tum_folder(tmp_path / "raw", frames=3, depth=False, masks=False)
    sequences = {"s": {"source": "tum", "path": str(tmp_path / "raw")}}
    ingest(tmp_path, sequences)
    assert make_pipeline(tmp_path, sequences).plan(stage="ingest")[0] == []
    cv2.imwrite(str(next((tmp_path / "raw" / "rgb").iterdir())), np.zeros(SIZE + (3,), np.uint8))
    plan, _ = make_pipeline(tmp_path, sequences).plan(stage="ingest")
    assert [s.key for s in plan] == [("ingest", "s")] and "source files changed" in plan[0].reasons


def _break_and_expect(tmp_path, breakage, words, entry_extra=None, frames=4):
    raw = tmp_path / "raw"
    write_tum_folder(raw, frames=frames)
    breakage(raw)
    entry = {"source": "tum", "path": str(raw), **(entry_extra or {})}
    with pytest.raises((StepFailed, CatalogError), match=words):
        ingest(tmp_path, {"s": entry})


def _rgb(raw: Path, i: int) -> Path:
    return sorted((raw / "rgb").iterdir())[i]


def _rewrite_rgb_list(raw: Path, edit):
    lines = (raw / "rgb.txt").read_text().splitlines()
    (raw / "rgb.txt").write_text("\n".join(edit(lines)) + "\n")


@pytest.mark.parametrize(
    "breakage, words",
    [
        (lambda raw: _rgb(raw, 2).unlink(), r"at frame 2: image .*\.png does not exist; restore it, fix its list entry, or set ingest.skip_bad_frames"),
        (lambda raw: _rgb(raw, 1).write_bytes(b"garbage"), r"at frame 1: image .*\.png cannot be decoded \(corrupt or not an image\)"),
        (lambda raw: (raw / "rgb.txt").unlink(), r"list file .*rgb\.txt does not exist; the TUM layout needs it"),
        (lambda raw: _rewrite_rgb_list(raw, lambda l: l + [l[-1]]), r"rgb\.txt:7: duplicate timestamp"),
        (lambda raw: _rewrite_rgb_list(raw, lambda l: l[:2] + [l[3], l[2]] + l[4:]), r"rgb\.txt:4: decreasing timestamp"),
        (lambda raw: _rewrite_rgb_list(raw, lambda l: l[:2]), r"rgb\.txt lists no frames; an empty sequence"),
        (lambda raw: cv2.imwrite(str(_rgb(raw, 3)), np.zeros((40, 64, 3), np.uint8)), r"image is 64x40, but the sequence's first frame .* is 64x48"),
        (lambda raw: (raw / "camera.yaml").unlink(), r"unknown camera: no 'camera:' key and no camera.yaml .* known camera \(bonn, freiburg1"),
        (
            lambda raw: (raw / "groundtruth.txt").write_text("\n".join((raw / "groundtruth.txt").read_text().splitlines()[:10]) + "\n"),
            r"groundtruth\.txt does not cover frame 2 \(timestamp 100\.066667, .*\): no pose within 0\.02 s \(2 of 4 frames uncovered",
        ),
        (lambda raw: (sorted((raw / "masks").iterdir())[0]).unlink(), r"at frame 0: mask .*masks/100\.000000\.png does not exist"),
    ],
    ids=["missing-image", "corrupt-image", "missing-list", "duplicate", "decreasing", "empty", "mixed-size", "no-camera", "gt-gap", "missing-mask"],
)
def test_bad_input_errors_name_the_file_and_what_to_do(tmp_path, breakage, words):
    _break_and_expect(tmp_path, breakage, words)


def test_unknown_camera_name_and_bad_keys_are_catalog_errors(tmp_path):
    write_tum_folder(tmp_path / "raw", frames=4)
    # Not a known name, so a file next to the catalog, which does not exist: refused before anything runs.
    with pytest.raises(GGDError, match=r"extra\.yaml: sequence 's': camera '.*/kinect9' is neither a known camera \(bonn, freiburg1"):
        ingest(tmp_path, {"s": {"source": "tum", "path": str(tmp_path / "raw"), "camera": "kinect9"}})
    _break_and_expect(tmp_path, lambda raw: None, r"catalog sequence 's': key 'sequence' is not used by source 'tum'", {"sequence": "x"})
    _break_and_expect(tmp_path, lambda raw: None, r"resolution must be the long side in pixels", {"resolution": "big"})


def test_skip_bad_frames_records_what_was_dropped(tmp_path, capsys):
    raw = tmp_path / "raw"
    times = write_tum_folder(raw, frames=6)
    _rgb(raw, 1).write_bytes(b"garbage")
    cv2.imwrite(str(_rgb(raw, 4)), np.zeros((40, 64, 3), np.uint8))
    gt_lines = (raw / "groundtruth.txt").read_text().splitlines()
    (raw / "groundtruth.txt").write_text("\n".join(gt_lines[:-8]) + "\n")  # the last frame loses its pose
    pipeline, manifests = ingest(tmp_path, {"s": {"source": "tum", "path": str(raw)}}, ["ingest.skip_bad_frames=true"])
    skipped = manifests[0]["counts"]["skipped"]
    assert [s["position"] for s in skipped] == [1, 4, 5]
    assert "cannot be decoded" in skipped[0]["reason"] and "first frame" in skipped[1]["reason"] and "ground-truth" in skipped[2]["reason"]
    out = frames_dir(pipeline, "s")
    assert zarr.open(str(out / "frames.zarr"), mode="r").shape[0] == 3
    assert zarr.open(str(out / "gt_depth.zarr"), mode="r").shape[0] == 3
    np.testing.assert_allclose(pd.read_parquet(out / "frames.parquet")["timestamp"], times[[0, 2, 3]])
    assert pd.read_parquet(out / "gt_poses.parquet")["index"].tolist() == [0, 1, 2]
    stored = json.loads((pipeline.catalog.data_dir / "manifests/ingest/s.json").read_text())
    assert [s["position"] for s in stored["counts"]["skipped"]] == [1, 4, 5]
    # The terminal says which frames were dropped, and why, not only the manifest.
    told = [line for line in capsys.readouterr().err.splitlines() if line.startswith("warning: ingest[s]: skipped source frame")]
    assert [line.split("skipped source frame ")[1].split(" ")[0] for line in told] == ["1", "4", "5"]
    assert "cannot be decoded" in told[0] and str(_rgb(raw, 1)) in told[0] and len(stored["warnings"]) == 3


def test_unlisted_images_and_timestamp_gaps_are_warned_about(tmp_path, capsys):
    raw = tmp_path / "raw"
    write_tum_folder(raw, frames=9, depth=False, masks=False, gt=False)
    lines = (raw / "rgb.txt").read_text().splitlines()
    (raw / "rgb.txt").write_text("\n".join(lines[:5] + lines[8:]) + "\n")  # frames 3, 4 and 5 left out of the list
    pipeline, manifests = ingest(tmp_path, {"s": {"source": "tum", "path": str(raw)}})
    err = capsys.readouterr().err
    assert manifests[0]["counts"]["frames"] == 6
    assert f"warning: ingest[s]: 3 file(s) in {raw / 'rgb'} are not listed in {raw / 'rgb.txt'} and were not ingested: " \
           "100.100000.png, 100.133333.png, 100.166667.png" in err
    assert "warning: ingest[s]: source frames 2 and 3 (100.066667.png, 100.200000.png) are 0.133 s apart, 4x the median " \
           "frame interval of 0.0333 s" in err
    assert manifests[0]["warnings"] == [line.removeprefix("warning: ingest[s]: ") for line in err.splitlines() if line.startswith("warning")]


def test_failed_ingest_leaves_the_previous_one_untouched(tmp_path):
    raw = tmp_path / "raw"
    write_tum_folder(raw, frames=4)
    sequences = {"s": {"source": "tum", "path": str(raw)}}
    pipeline, _ = ingest(tmp_path, sequences)
    out = frames_dir(pipeline, "s")
    before = zarr.open(str(out / "frames.zarr"), mode="r")[:]
    manifest = (pipeline.catalog.data_dir / "manifests/ingest/s.json").read_text()
    _rgb(raw, 3).write_bytes(b"garbage")
    with pytest.raises(StepFailed, match="cannot be decoded"):
        ingest(tmp_path, sequences)
    np.testing.assert_array_equal(zarr.open(str(out / "frames.zarr"), mode="r")[:], before)
    assert (pipeline.catalog.data_dir / "manifests/ingest/s.json").read_text() == manifest
    assert sorted(p.name for p in out.iterdir()) == ["frames.parquet", "frames.zarr", "gt_depth.zarr", "gt_masks.zarr", "gt_poses.parquet"]


def test_bonn_source_converts_ground_truth_and_uses_the_bonn_camera(tmp_path):
    raw = tmp_path / "raw"
    write_tum_folder(raw, frames=3, depth=False, masks=False, camera=False)
    # Without a camera file the Bonn calibration (640x480) applies; these small frames need their own.
    with pytest.raises(StepFailed, match=r"calibrated for 640x480"):
        ingest(tmp_path, {"b": {"source": "bonn", "path": str(raw)}})
    (raw / "camera.yaml").write_text(CAMERA_YAML)
    pipeline, _ = ingest(tmp_path, {"b": {"source": "bonn", "path": str(raw)}, "t": {"source": "tum", "path": str(raw)}})
    from ggd_flow.io.bonn import bonn_camera_poses

    columns = ["tx", "ty", "tz", "qx", "qy", "qz", "qw"]
    bonn = pose_from_tum(pd.read_parquet(frames_dir(pipeline, "b") / "gt_poses.parquet")[columns].to_numpy())
    tum = pose_from_tum(pd.read_parquet(frames_dir(pipeline, "t") / "gt_poses.parquet")[columns].to_numpy())
    np.testing.assert_allclose(bonn, bonn_camera_poses(tum), atol=1e-6)
    assert not np.allclose(bonn, tum, atol=1e-2)


def test_fr2_desk_20_ingests_20_frames_with_20_poses(tmp_path, shared_dir):
    path = shared_dir / "data/tum/fr2_desk_20"
    pipeline, manifests = ingest(tmp_path, {"fr2": {"source": "tum", "path": str(path)}})
    out = frames_dir(pipeline, "fr2")
    frames = zarr.open(str(out / "frames.zarr"), mode="r")
    assert frames.shape == (20, 240, 320, 3)
    poses = pd.read_parquet(out / "gt_poses.parquet")
    assert len(poses) == 20 and manifests[0]["counts"]["gt_poses"] == 20
    # The excerpt moves about 0.33 m: the associated poses must show that, not a constant.
    travelled = np.linalg.norm(np.diff(poses[["tx", "ty", "tz"]].to_numpy(), axis=0), axis=1).sum()
    assert 0.25 < travelled < 0.45
    raw_times = [float(line.split()[0]) for line in (path / "rgb.txt").read_text().splitlines() if not line.startswith("#")]
    np.testing.assert_allclose(poses["timestamp"], raw_times)
    assert not (out / "gt_depth.zarr").exists() and not (out / "gt_masks.zarr").exists()


@pytest.mark.parametrize("sequence", ["car-shadow"])
def test_davis_sequence_ingests_with_its_masks(tmp_path, shared_dir, sequence):
    root = shared_dir / "data/davis2016"
    count = len(list((root / "JPEGImages/480p" / sequence).iterdir()))
    pipeline, manifests = ingest(tmp_path, {"d": {"source": "davis", "path": str(root), "sequence": sequence}})
    out = frames_dir(pipeline, "d")
    frames = zarr.open(str(out / "frames.zarr"), mode="r")
    masks = zarr.open(str(out / "gt_masks.zarr"), mode="r")
    assert frames.shape == (count, 180, 320, 3) and masks.shape == (count, 180, 320)
    assert dict(frames.attrs)["camera"] == "nominal" and dict(frames.attrs)["original_size"] == [480, 854]
    fraction = np.mean([masks[i].mean() for i in (0, count - 1)])
    assert 0.005 < fraction < 0.5  # a foreground object, neither empty nor everything
    raw_mask = cv2.imread(str(root / "Annotations/480p" / sequence / "00000.png"), cv2.IMREAD_GRAYSCALE) > 127
    assert abs(masks[0].mean() - raw_mask.mean()) < 0.01
    np.testing.assert_allclose(pd.read_parquet(out / "frames.parquet")["timestamp"][:2], [0.0, 1 / 24])


def test_toy_source_generates_its_raw_folder_once(tmp_path):
    entry = {"source": "toy", "seed": 4, "frames": 2, "size": [32, 48], "movers": 1}
    pipeline, manifests = ingest(tmp_path, {"toy": entry})
    raw = pipeline.catalog.data_dir / "01_raw" / "toy"
    stamp_time = (raw / "toy.json").stat().st_mtime_ns
    counts = manifests[0]["counts"]
    assert (counts["frames"], counts["gt_poses"], counts["gt_depth"], counts["gt_masks"]) == (2, 2, 2, 2)
    frames = zarr.open(str(frames_dir(pipeline, "toy") / "frames.zarr"), mode="r")
    assert frames.shape == (2, 32, 48, 3)  # 48 px is below the default long side 320: not enlarged
    # A parameter change re-runs ingest but reuses the generated folder (its stamp matches).
    pipeline, _ = ingest(tmp_path, {"toy": entry}, ["ingest.resolution=24"])
    assert zarr.open(str(frames_dir(pipeline, "toy") / "frames.zarr"), mode="r").shape == (2, 16, 24, 3)
    assert (raw / "toy.json").stat().st_mtime_ns == stamp_time


def test_camera_auto_is_colmaps_default_and_says_so(tmp_path, capsys):
    raw = tmp_path / "clip"
    write_tum_folder(raw, frames=3, depth=False, masks=False, gt=False, camera=False)
    images = {"source": "images", "path": str(raw / "rgb"), "fps": 30, "camera": "auto", "resolution": None}
    pipeline, _ = ingest(tmp_path, {"phone": images})
    frames = zarr.open(str(frames_dir(pipeline, "phone") / "frames.zarr"), mode="r")
    height, width = SIZE
    np.testing.assert_allclose(frames.attrs["intrinsics"], [[1.2 * width, 0, (width - 1) / 2], [0, 1.2 * width, (height - 1) / 2], [0, 0, 1]])
    assert frames.attrs["camera"] == "auto" and frames.attrs["distortion"] == []
    assert "warning: ingest[phone]: no calibration (camera: auto): assumed COLMAP's default pinhole for its 64x48 images, " \
           "focal length 1.2 x 64 = 76.8 px, principal point at the image centre, no distortion" in capsys.readouterr().err


def test_camera_names_and_files_follow_one_rule(tmp_path):
    """A known name is that camera, even next to a file of that name; anything else is a file relative to the catalog."""
    raw = tmp_path / "data" / "seq"
    write_tum_folder(raw, frames=2, depth=False, masks=False, gt=False, camera=False)
    (raw / "freiburg1").write_text("fx: 1\nfy: 1\ncx: 0\ncy: 0\n")  # ignored: freiburg1 is a name
    (tmp_path / "cams").mkdir()
    (tmp_path / "cams" / "small").write_text(CAMERA_YAML)  # no .yaml suffix: still a file, next to the catalog
    pipeline = make_pipeline(tmp_path, {"named": {"source": "tum", "path": str(raw), "camera": "freiburg1"},
                                        "filed": {"source": "tum", "path": str(raw), "camera": "cams/small"}})
    assert pipeline.catalog.sequences["named"]["camera"] == "freiburg1"
    assert pipeline.catalog.sequences["filed"]["camera"] == str(tmp_path / "cams" / "small")
    with pytest.raises(StepFailed, match="camera 'freiburg1' is calibrated for 640x480"):
        run_sequential(pipeline, pipeline.plan(stage="ingest", seqs=["named"])[0])
    run_sequential(pipeline, pipeline.plan(stage="ingest", seqs=["filed"])[0])
    assert zarr.open(str(frames_dir(pipeline, "filed") / "frames.zarr"), mode="r").attrs["camera"] == str(tmp_path / "cams" / "small")


def _write_tiny_davis(root: Path) -> None:
    """Two 8-frame DAVIS sequences: 'walk' (a square moving right) and 'ball' (a disc moving down)."""
    rng = np.random.default_rng(7)
    rows, cols = np.mgrid[0:40, 0:60]
    for seq in ("walk", "ball"):
        (root / "JPEGImages/480p" / seq).mkdir(parents=True)
        (root / "Annotations/480p" / seq).mkdir(parents=True)
        for i in range(8):
            if seq == "walk":
                mask = (rows >= 5) & (rows < 15) & (cols >= 4 + 2 * i) & (cols < 14 + 2 * i)
            else:
                mask = (rows - 12 - i) ** 2 + (cols - 40) ** 2 <= 36
            cv2.imwrite(str(root / "JPEGImages/480p" / seq / f"{i:05d}.jpg"), rng.integers(0, 256, (40, 60, 3), dtype=np.uint8))
            cv2.imwrite(str(root / "Annotations/480p" / seq / f"{i:05d}.png"), np.where(mask, 255, 0).astype(np.uint8))


def test_a_pasted_davis_composite_is_generated_once_and_takes_the_davis_root_of_its_background(tmp_path):
    davis = tmp_path / "davis"
    _write_tiny_davis(davis)
    sequences = {"davis_walk": {"source": "davis", "path": str(davis), "sequence": "walk"},
                 "davis_ball": {"source": "davis", "path": str(davis), "sequence": "ball"},
                 "paste_walk__ball": {"source": "davis", "sequence": "walk", "resolution": None,
                                      "paste": {"objects": ["ball"], "coverage": 0.08, "seed": 3}}}
    pipeline, manifests = ingest(tmp_path, sequences)
    raw = pipeline.catalog.data_dir / "01_raw" / "paste_walk__ball"
    stamp = json.loads((raw / "composite.json").read_text())
    assert stamp["background"] == "davis:walk" and stamp["davis_root"] == str(davis)
    masks = zarr.open(str(frames_dir(pipeline, "paste_walk__ball") / "gt_masks.zarr"), mode="r")
    own = zarr.open(str(frames_dir(pipeline, "davis_walk") / "gt_masks.zarr"), mode="r")
    assert masks.shape == (8, 40, 60)
    for t in range(8):
        assert (masks[t] | ~own[t]).all() and (masks[t] & ~own[t]).any()  # its own object and the pasted one
    # Up to date on a rerun; a changed object source re-ingests it (its files are in the fingerprint).
    assert make_pipeline(tmp_path, sequences).plan(stage="ingest")[0] == []
    mask_file = davis / "Annotations/480p/ball/00003.png"
    cv2.imwrite(str(mask_file), np.zeros((40, 60), np.uint8))
    plan, _ = make_pipeline(tmp_path, sequences).plan(stage="ingest")
    assert sorted(step.key[1] for step in plan) == ["davis_ball", "paste_walk__ball"]
    pipeline, _ = ingest(tmp_path, sequences)
    masks = zarr.open(str(frames_dir(pipeline, "paste_walk__ball") / "gt_masks.zarr"), mode="r")
    np.testing.assert_array_equal(masks[3], own[3])  # the object's frame is empty now, and so is its pasted copy
    assert (masks[4] & ~own[4]).any()


def test_a_pasted_composite_needs_a_davis_root_and_valid_paste_keys(tmp_path):
    orphan = {"p": {"source": "davis", "sequence": "walk", "paste": {"objects": ["ball"]}}}
    with pytest.raises(GGDError, match=r"pastes onto DAVIS 'walk' but has no 'path:' and the catalog has no 'davis_walk' entry"):
        ingest(tmp_path, orphan)
    for paste, message in (({"objects": ["ball"], "speed": 2}, "paste key 'speed' is unknown; allowed: objects, coverage"),
                           ({"coverage": 0.1}, "paste needs 'objects', a list of DAVIS sequence names"),
                           ({"objects": ["ball"], "coverage": 2.0}, "paste: composite option 'coverage' = 2.0 is invalid"),
                           ("ball", "'paste' must be a mapping")):
        entry = {"source": "davis", "path": str(tmp_path), "sequence": "walk", "paste": paste}
        with pytest.raises(CatalogError, match=message):
            make_pipeline(tmp_path, {"p": entry})
