"""Composite sequences: DAVIS objects pasted onto a static TUM-layout background, or onto another DAVIS
sequence (ggd_flow.io.composite)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from ggd_flow.cli import main
from ggd_flow.errors import InputDataError
from ggd_flow.io import composite
from ggd_flow.io.camera import KNOWN_CAMERAS
from ggd_flow.io.composite import (
    CompositeConfig, Cutout, Placement, choose_start, cut_out, davis_frame, is_spoiled, paste_objects,
    pinhole_coordinates, plan_tracks, read_stamp, union_mask, write_composite_sequence, write_davis_composite,
)
from ggd_flow.io.davis import list_davis_sequence
from ggd_flow.io.sources import open_source
from ggd_flow.io.spec import SequenceSpec

BG_SIZE = (48, 64)
CAMERA_YAML = "width: 64\nheight: 48\nfx: 60.0\nfy: 61.0\ncx: 31.7\ncy: 23.2\ndistortion: [0.05, -0.02, 0.001, 0.0005, 0.0]\n"


def _disc(h: int, w: int) -> np.ndarray:
    rows, cols = np.mgrid[0:h, 0:w]
    return ((rows - (h - 1) / 2) / (h / 2)) ** 2 + ((cols - (w - 1) / 2) / (w / 2)) ** 2 <= 1.0


def _cutout(h: int = 12, w: int = 16, value: int = 250, corner=(0, 0)) -> Cutout:
    return Cutout(np.full((h, w, 3), value, np.uint8), _disc(h, w), corner)


def _background(size=BG_SIZE, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 100, (*size, 3), dtype=np.uint8)


# --- pasting --------------------------------------------------------------------------------------

def test_paste_changes_only_the_mask_pixels_and_all_of_them():
    background = _background()
    frame, mask = paste_objects(background, [_cutout()], [Placement(10.3, 7.6, 1.0)])
    assert frame.shape == background.shape and frame.dtype == np.uint8 and mask.shape == BG_SIZE and mask.dtype == bool
    np.testing.assert_array_equal(frame[~mask], background[~mask])  # bit-identical outside the mask
    change = np.abs(frame.astype(int) - background.astype(int)).min(axis=2)
    assert change[mask].min() >= (250 - 100) // 2  # at least half opaque on every mask pixel
    assert abs(int(mask.sum()) - int(_disc(12, 16).sum())) <= 6
    interior = cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    assert interior.any() and (frame[interior] == 250).all()  # opaque inside the feathered edge
    np.testing.assert_array_equal(union_mask(BG_SIZE, [_cutout()], [Placement(10.3, 7.6, 1.0)]), mask)


def test_integer_placement_at_scale_one_reproduces_the_cutout_mask():
    cutout = _cutout()
    _, mask = paste_objects(_background(), [cutout], [Placement(20, 5, 1.0)])
    expected = np.zeros(BG_SIZE, bool)
    expected[5:17, 20:36] = cutout.mask
    np.testing.assert_array_equal(mask, expected)


def test_scaling_and_clipping_at_the_frame_edge():
    base = int(_disc(12, 16).sum())
    for scale in (2.0, 0.5):
        _, mask = paste_objects(_background(), [_cutout()], [Placement(20.0, 10.0, scale)])
        assert mask.sum() == pytest.approx(base * scale**2, rel=0.15)
    _, clipped = paste_objects(_background(), [_cutout()], [Placement(-8.0, -6.0, 1.0)])
    assert 0 < clipped.sum() < base / 2 and clipped[0, 0]
    frame, outside = paste_objects(_background(), [_cutout()], [Placement(100.0, 5.0, 1.0)])
    assert not outside.any() and (frame == _background()).all()


def test_later_objects_are_in_front_and_masks_are_united():
    first, second = _cutout(value=200), _cutout(value=30)
    frame, mask = paste_objects(np.zeros((*BG_SIZE, 3), np.uint8), [first, second], [Placement(10, 10, 1.0), Placement(16, 10, 1.0)])
    expected = np.zeros(BG_SIZE, bool)
    expected[10:22, 10:26] |= first.mask
    expected[10:22, 16:32] |= second.mask
    np.testing.assert_array_equal(mask, expected)
    assert (frame[16, 21] == 30).all() and (frame[16, 12] == 200).all()


def test_wrong_shapes_are_refused():
    background, good = _background(), _cutout()
    with pytest.raises(AssertionError, match="background is"):
        paste_objects(background[..., 0], [good], [Placement(0, 0, 1)])
    with pytest.raises(AssertionError, match="mask is"):
        paste_objects(background, [Cutout(good.rgb, good.mask[:-1])], [Placement(0, 0, 1)])
    with pytest.raises(AssertionError, match="mask is"):
        paste_objects(background, [Cutout(good.rgb, good.mask.astype(np.uint8))], [Placement(0, 0, 1)])
    with pytest.raises(AssertionError, match="one placement per cutout"):
        paste_objects(background, [good, good], [Placement(0, 0, 1)])
    with pytest.raises(AssertionError, match="scale"):
        paste_objects(background, [good], [Placement(0, 0, 0.0)])
    with pytest.raises(AssertionError, match="pinhole_xy"):
        paste_objects(background, [good], [Placement(0, 0, 1)], np.zeros((*BG_SIZE, 2), np.float64))
    with pytest.raises(AssertionError, match="image is"):
        cut_out(background[..., :2], np.ones(BG_SIZE, bool))


def test_a_rectangle_pasted_through_the_lens_is_a_rectangle_once_undistorted():
    camera = KNOWN_CAMERAS["freiburg2"]
    k, distortion = camera.intrinsics(), np.array(camera.distortion)
    size = (480, 640)
    rectangle = Cutout(np.full((60, 80, 3), 255, np.uint8), np.ones((60, 80), bool))
    _, raw = paste_objects(np.zeros((*size, 3), np.uint8), [rectangle], [Placement(540, 400, 1.0)], pinhole_coordinates(k, distortion, size))
    expected = np.zeros(size, bool)
    expected[400:460, 540:620] = True
    maps = cv2.initUndistortRectifyMap(k, distortion, None, k, size[::-1], cv2.CV_32FC1)
    undistorted = cv2.remap(raw.astype(np.uint8), *maps, cv2.INTER_NEAREST) > 0
    np.testing.assert_array_equal(undistorted, expected)
    assert (raw & expected).sum() / (raw | expected).sum() < 0.9  # in the raw image the lens moved and bent it


# --- cutting out and choosing source frames -------------------------------------------------------

def test_cut_out_crops_to_the_mask_and_remembers_the_corner():
    image = np.random.default_rng(1).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    mask = np.zeros((20, 30), bool)
    mask[4:9, 11:15] = True
    mask[6, 20] = True
    cut = cut_out(image, mask)
    assert cut.corner == (11, 4) and cut.mask.shape == (5, 10) and cut.rgb.shape == (5, 10, 3)
    np.testing.assert_array_equal(cut.rgb, image[4:9, 11:21])
    assert cut_out(image, np.zeros((20, 30), bool)) is None


def test_spoiled_frames_are_absent_cut_off_or_split():
    mask = np.zeros((40, 60), bool)
    assert is_spoiled(mask)
    mask[10:30, 10:40] = True
    assert not is_spoiled(mask)
    mask[5, 50] = True  # a speck is no occluder
    assert not is_spoiled(mask)
    split = mask.copy()
    split[10:30, 24:27] = False
    assert is_spoiled(split)
    edge = mask.copy()
    edge[10:30, 58:60] = True
    assert is_spoiled(edge)


def test_source_runs_play_back_and_forth_and_prefer_clean_large_runs():
    assert [davis_frame(2, t, 4) for t in range(8)] == [2, 3, 2, 1, 0, 1, 2, 3]
    assert [davis_frame(0, t, 1) for t in range(3)] == [0, 0, 0]
    spoiled = np.array([True, False, False, False, False, False, True, False])
    area = np.array([9, 9, 9, 9, 9, 2, 9, 9])
    # runs of 3 inside the sequence: only starts 1 and 2 are clean; start 3 is clean but shows a small object
    starts = {choose_start(spoiled, area, 3, np.random.default_rng(seed)) for seed in range(30)}
    assert starts == {1, 2}
    assert choose_start(spoiled, area, 20, np.random.default_rng(0)) in range(8)


def test_config_values_are_checked():
    with pytest.raises(InputDataError, match="'coverage' = 1.5 is invalid"):
        CompositeConfig(coverage=1.5)
    with pytest.raises(InputDataError, match="'object_scale'.*2 positive numbers"):
        CompositeConfig(objects=2, object_scale=(1.0,))
    with pytest.raises(InputDataError, match="'objects'"):
        CompositeConfig(objects=0)
    assert CompositeConfig(objects=3, sequences=("a", "b")).object_sequences() == ["a", "b", "a"]


def _moving_objects(objects: int, frames: int) -> list[list[Cutout]]:
    """Object i: a disc drifting right in its own source frame, growing a little."""
    return [[Cutout(np.full((10 + t, 14 + t, 3), 40 * i, np.uint8), _disc(10 + t, 14 + t), (3 * t, 5 + i)) for t in range(frames)]
            for i in range(objects)]


def test_planned_tracks_reach_the_target_coverage_reproducibly():
    size, objects = (60, 80), _moving_objects(3, 6)
    config = CompositeConfig(objects=3, coverage=0.3, seed=4)
    tracks = plan_tracks(objects, size, config)
    assert tracks == plan_tracks(objects, size, config)
    assert tracks != plan_tracks(objects, size, CompositeConfig(objects=3, coverage=0.3, seed=5))
    coverage = np.mean([union_mask(size, [o[t] for o in objects], [tr.placement(o[t], t, 6) for o, tr in zip(objects, tracks)]).mean()
                        for t in range(6)])
    assert coverage == pytest.approx(0.3, rel=0.03)
    assert len({tr.scale for tr in tracks}) == 1  # the objects keep their relative sizes


# --- the writer ------------------------------------------------------------------------------------

def _write_davis(root: Path) -> None:
    """Two tiny DAVIS sequences: 'blob' (a textured disc moving right) and 'bar' (a block moving down)."""
    rng = np.random.default_rng(3)
    for seq, frames in (("blob", 10), ("bar", 8)):
        (root / "JPEGImages/480p" / seq).mkdir(parents=True)
        (root / "Annotations/480p" / seq).mkdir(parents=True)
        for i in range(frames):
            image = rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)
            mask = np.zeros((40, 60), np.uint8)
            if seq == "blob":
                mask[8:28, 5 + 2 * i:29 + 2 * i][_disc(20, 24)] = 255
            else:
                mask[4 + i:20 + i, 20:34] = 255
            cv2.imwrite(str(root / "JPEGImages/480p" / seq / f"{i:05d}.png"), image)
            cv2.imwrite(str(root / "Annotations/480p" / seq / f"{i:05d}.png"), mask)


def _write_background(root: Path, frames: int = 5) -> list[float]:
    (root / "rgb").mkdir(parents=True)
    times = [100.0 + i / 10 for i in range(frames)]
    for i, t in enumerate(times):
        cv2.imwrite(str(root / "rgb" / f"{t:.6f}.png"), _background(seed=i))
    (root / "rgb.txt").write_text("# timestamp filename\n" + "".join(f"{t:.6f} rgb/{t:.6f}.png\n" for t in times))
    (root / "groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw\n"
                                          + "".join(f"{t:.4f} 0.1 0.2 {i * 0.01:.2f} 0 0 0 1\n" for i, t in enumerate(times)))
    (root / "camera.yaml").write_text(CAMERA_YAML)
    return times


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("inputs")
    _write_davis(root / "davis")
    times = _write_background(root / "bg")
    return root / "bg", root / "davis", times


CONFIG = CompositeConfig(sequences=("blob", "bar"), objects=2, coverage=0.2, seed=1)


def test_writer_layout_lists_masks_and_stamp(inputs, tmp_path):
    background, davis, times = inputs
    out = write_composite_sequence(tmp_path / "comp", background, davis, CONFIG)
    assert out == tmp_path / "comp"
    assert sorted(p.name for p in out.iterdir()) == ["camera.yaml", "composite.json", "groundtruth.txt", "masks", "rgb", "rgb.txt"]
    names = [f"{t:.6f}.png" for t in times]
    assert sorted(p.name for p in (out / "rgb").iterdir()) == names == sorted(p.name for p in (out / "masks").iterdir())
    rows = [line.split() for line in (out / "rgb.txt").read_text().splitlines() if not line.startswith("#")]
    assert rows == [[f"{t:.6f}", f"rgb/{n}"] for t, n in zip(times, names)]
    for name in ("groundtruth.txt", "camera.yaml"):
        assert (out / name).read_bytes() == (background / name).read_bytes()
    coverages = []
    for i, name in enumerate(names):
        mask = cv2.imread(str(out / "masks" / name), cv2.IMREAD_UNCHANGED)
        assert mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255}
        frame = cv2.imread(str(out / "rgb" / name))
        np.testing.assert_array_equal(frame[mask == 0], cv2.imread(str(background / "rgb" / name))[mask == 0])
        coverages.append((mask == 255).mean())
    stamp = read_stamp(out)
    assert stamp["config"]["sequences"] == ["blob", "bar"] and stamp["frames"] == len(times)
    assert [o["sequence"] for o in stamp["objects"]] == ["blob", "bar"]
    (first, last), = stamp["objects"][0]["davis_frames"]  # one run of consecutive frames
    assert last == first + len(times) - 1
    assert stamp["mean_coverage"] == pytest.approx(np.mean(coverages), abs=1e-6)
    assert stamp["mean_coverage"] == pytest.approx(0.2, rel=0.05)
    assert not list(tmp_path.glob(".comp.*")), "no temporary folder left behind"


def test_it_reads_back_as_a_tum_sequence_with_masks(inputs, tmp_path):
    background, davis, times = inputs
    out = write_composite_sequence(tmp_path / "comp", background, davis, CONFIG)
    source = open_source(SequenceSpec.from_entry({"source": "tum", "path": str(out)}, "c"), 0.02)
    assert source.has_masks and len(source.frames) == len(times) and source.camera.has_distortion
    np.testing.assert_allclose(source.timestamps(), times)
    frames = list(source.iter_frames())
    assert all(f.error is None and f.mask.shape == BG_SIZE and f.mask.any() for f in frames)


def test_a_background_longer_than_the_davis_sequence_plays_it_back_and_forth(inputs, tmp_path):
    _, davis, _ = inputs
    times = _write_background(tmp_path / "long", frames=12)
    out = write_composite_sequence(tmp_path / "comp", tmp_path / "long", davis, CompositeConfig(sequences=("bar",), coverage=0.1))
    runs = read_stamp(out)["objects"][0]["davis_frames"]
    played = [k for first, last in runs for k in range(first, last + (1 if last >= first else -1), 1 if last >= first else -1)]
    assert played == [davis_frame(played[0], t, 8) for t in range(len(times))]
    assert len(runs) >= 2 and max(played) == 7


def test_same_seed_gives_identical_files_and_another_seed_differs(inputs, tmp_path):
    background, davis, _ = inputs
    first = write_composite_sequence(tmp_path / "a", background, davis, CONFIG)
    second = write_composite_sequence(tmp_path / "b", background, davis, CONFIG)
    files = sorted(p.relative_to(first) for p in first.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(second) for p in second.rglob("*") if p.is_file())
    assert all((first / f).read_bytes() == (second / f).read_bytes() for f in files)
    other = write_composite_sequence(tmp_path / "c", background, davis, CompositeConfig(sequences=("blob", "bar"), objects=2, coverage=0.2, seed=2))
    assert any((first / f).read_bytes() != (other / f).read_bytes() for f in files if f.parts[0] == "masks")


def test_rewrite_replaces_an_older_composite(inputs, tmp_path):
    background, davis, _ = inputs
    out = write_composite_sequence(tmp_path / "comp", background, davis, CONFIG)
    write_composite_sequence(out, background, davis, CompositeConfig(sequences=("bar",), coverage=0.1))
    assert read_stamp(out)["config"]["sequences"] == ["bar"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["comp"]


def test_interrupted_write_keeps_the_previous_composite(inputs, tmp_path, monkeypatch):
    background, davis, _ = inputs
    out = write_composite_sequence(tmp_path / "comp", background, davis, CONFIG)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    calls = []

    def failing_paste(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return paste_objects(*args, **kwargs)

    monkeypatch.setattr(composite, "paste_objects", failing_paste)
    with pytest.raises(KeyboardInterrupt):
        write_composite_sequence(out, background, davis, CompositeConfig(sequences=("bar",), coverage=0.1))
    calls.clear()
    with pytest.raises(KeyboardInterrupt):
        write_composite_sequence(tmp_path / "fresh", background, davis, CONFIG)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["comp"]


def test_refuses_to_overwrite_a_folder_that_is_not_a_composite(inputs, tmp_path):
    background, davis, _ = inputs
    other = tmp_path / "photos"
    other.mkdir()
    (other / "holiday.jpg").write_bytes(b"not mine")
    with pytest.raises(InputDataError, match=r"photos exists and is not a composite sequence folder.*remove it"):
        write_composite_sequence(other, background, davis, CONFIG)
    assert (other / "holiday.jpg").read_bytes() == b"not mine"
    with pytest.raises(InputDataError, match="not a composite"):
        write_composite_sequence(background, background, davis, CONFIG)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert read_stamp(write_composite_sequence(empty, background, davis, CONFIG)) is not None


def test_bad_inputs_name_the_file_and_what_to_do(inputs, tmp_path):
    background, davis, _ = inputs
    with pytest.raises(InputDataError, match=r"DAVIS sequence 'nope' is not under .*available: bar, blob"):
        write_composite_sequence(tmp_path / "o", background, davis, CompositeConfig(sequences=("nope",)))
    with pytest.raises(InputDataError, match=r"start frame 30 of object 0 is beyond DAVIS sequence 'bar'.*below 8"):
        write_composite_sequence(tmp_path / "o", background, davis, CompositeConfig(sequences=("bar",), start_frames=(30,)))
    bare = tmp_path / "bare"
    shutil.copytree(background, bare)
    (bare / "camera.yaml").unlink()
    with pytest.raises(InputDataError, match=r"bare has no camera.yaml; write one"):
        write_composite_sequence(tmp_path / "o", bare, davis, CONFIG)
    assert not (tmp_path / "o").exists()


def test_davis_background_keeps_its_own_mask_and_adds_the_pasted_one(inputs, tmp_path):
    _, davis, _ = inputs
    config = CompositeConfig(sequences=("bar",), coverage=0.15, seed=2)
    out = write_davis_composite(tmp_path / "blob__bar", davis, "blob", config)
    assert sorted(p.name for p in out.iterdir()) == ["Annotations", "JPEGImages", "composite.json"]
    pairs, background = list_davis_sequence(out, "blob__bar"), list_davis_sequence(davis, "blob")
    assert len(pairs) == len(background) == 10 and all(frame.suffix == ".jpg" for frame, _ in pairs)
    pasted_share = []
    for t, ((frame_path, mask_path), (bg_frame, bg_mask)) in enumerate(zip(pairs, background)):
        mask, own = cv2.imread(str(mask_path), cv2.IMREAD_UNCHANGED) == 255, cv2.imread(str(bg_mask), cv2.IMREAD_UNCHANGED) == 255
        assert (mask | ~own).all(), f"frame {t}: the background's own object stays in the ground truth"
        added = mask & ~own
        assert added.any(), f"frame {t}: the pasted object is in the ground truth"
        # away from the objects the frame is the background as the same JPEG encoder gives it
        original = cv2.imread(str(bg_frame))
        encoded = cv2.imdecode(cv2.imencode(".jpg", original, [cv2.IMWRITE_JPEG_QUALITY, 95])[1], cv2.IMREAD_COLOR)
        far = cv2.dilate(mask.astype(np.uint8), np.ones((33, 33), np.uint8)) == 0  # 16 px: other JPEG blocks
        assert far.any() and np.abs(cv2.imread(str(frame_path)).astype(int) - encoded.astype(int))[far].max() <= 1
        pasted_share.append(added.mean())
    stamp = read_stamp(out)
    assert stamp["background"] == "davis:blob" and [o["sequence"] for o in stamp["objects"]] == ["bar"]
    assert stamp["frames"] == 10 and stamp["mean_coverage"] >= np.mean(pasted_share) - 1e-6
    assert stamp["mean_coverage"] == pytest.approx(0.15, rel=0.1)
    again = write_davis_composite(tmp_path / "again" / "blob__bar", davis, "blob", config)
    for (a, m), (b, n) in zip(pairs, list_davis_sequence(again, "blob__bar")):
        assert a.read_bytes() == b.read_bytes() and m.read_bytes() == n.read_bytes()  # reproducible


def test_davis_background_errors_and_replacement(inputs, tmp_path):
    _, davis, _ = inputs
    with pytest.raises(InputDataError, match=r"DAVIS background sequence 'nope' is not under .*choose one of: bar, blob"):
        write_davis_composite(tmp_path / "x", davis, "nope", CompositeConfig(sequences=("bar",)))
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    with pytest.raises(InputDataError, match="mine exists and is not a composite sequence folder"):
        write_davis_composite(other, davis, "blob", CompositeConfig(sequences=("bar",)))
    assert (other / "notes.txt").read_text() == "keep"
    out = write_davis_composite(tmp_path / "c", davis, "blob", CompositeConfig(sequences=("bar",), coverage=0.1))
    write_davis_composite(out, davis, "bar", CompositeConfig(sequences=("blob",), coverage=0.1))
    assert read_stamp(out)["background"] == "davis:bar" and len(list_davis_sequence(out, "c")) == 8
    assert not list(tmp_path.glob(".c.*")), "no temporary folder left behind"


def test_cli_writes_and_reports_the_coverage(inputs, tmp_path, capsys):
    background, davis, _ = inputs
    code = main(["composite", str(tmp_path / "cli"), "--background", str(background), "--davis", str(davis),
                 "--objects", "2", "--coverage", "0.15", "--seed", "3", "--sequences", "blob,bar"])
    printed = capsys.readouterr().out
    assert code == 0
    stamp = read_stamp(tmp_path / "cli")
    assert stamp["config"]["seed"] == 3 and stamp["config"]["objects"] == 2
    assert f"mean mask coverage {stamp['mean_coverage']:.3f} (target 0.15" in printed and "DAVIS 'bar'" in printed
    assert main(["composite", str(tmp_path / "bad"), "--background", str(background), "--davis", str(davis), "--coverage", "2"]) == 2
    assert "'coverage' = 2.0 is invalid" in capsys.readouterr().err


# --- on the real material --------------------------------------------------------------------------

def test_davis_objects_on_the_real_tum_excerpt(shared_dir, tmp_path):
    real = shared_dir / "data/tum/fr2_desk_20"
    background = tmp_path / "bg"  # the first 4 frames keep the test fast
    (background / "rgb").mkdir(parents=True)
    lines = [line for line in (real / "rgb.txt").read_text().splitlines() if not line.startswith("#")][:4]
    for line in lines:
        shutil.copyfile(real / line.split()[1], background / line.split()[1])
    (background / "rgb.txt").write_text("\n".join(lines) + "\n")
    for name in ("groundtruth.txt", "camera.yaml"):
        shutil.copyfile(real / name, background / name)
    out = write_composite_sequence(tmp_path / "comp", background, shared_dir / "data/davis2016", CompositeConfig(objects=2, coverage=0.25))
    stamp = read_stamp(out)
    assert [o["sequence"] for o in stamp["objects"]] == ["breakdance", "dog"]
    assert stamp["mean_coverage"] == pytest.approx(0.25, rel=0.06)
    source = open_source(SequenceSpec.from_entry({"source": "tum", "path": str(out), "camera": str(out / "camera.yaml")}, "c"), 0.02)
    assert source.has_masks and source.camera.has_distortion and len(source.frames) == 4
    for raw, line in zip(source.iter_frames(), lines):
        original = cv2.imread(str(real / line.split()[1]))[:, :, ::-1]
        assert raw.color.shape == (480, 640, 3) and raw.mask.shape == (480, 640)
        np.testing.assert_array_equal(raw.color[~raw.mask], original[~raw.mask])
        assert np.abs(raw.color.astype(int) - original.astype(int)).max(axis=2)[raw.mask].mean() > 20
    assert json.loads((out / "composite.json").read_text())["background"] == str(background)
