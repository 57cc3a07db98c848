"""``ggd-flow ate GT.txt EST.txt``: evo's numbers as one JSON object, clear exit-2 errors."""

from __future__ import annotations

import json

import pytest
from conftest import run_cli

KEYS = {"rmse", "mean", "median", "std", "min", "max", "pairs", "align", "scale"}


def trajectories(shared_dir):
    return shared_dir / "data" / "trajectories"


@pytest.mark.parametrize("estimate", ["freiburg1_xyz-ORB_kf_mono.txt", "freiburg1_xyz-rgbdslam.txt"])
def test_matches_evo_reference(shared_dir, estimate):
    folder = trajectories(shared_dir)
    gt = folder / "freiburg1_xyz-groundtruth.txt"
    expected = json.loads((folder / "reference_ape.json").read_text())[f"{estimate} vs {gt.name}"]
    for flags, evo_flag in ((["--align", "se3"], "-a"), ([], "-as")):
        result = run_cli("ate", str(gt), str(folder / estimate), *flags)
        report = json.loads(result.stdout)  # exactly one JSON document on stdout
        assert set(report) == KEYS
        assert report["align"] == ("se3" if flags else "sim3")  # sim3 by default
        for stat in ("rmse", "mean", "median", "std", "min", "max"):
            assert report[stat] == pytest.approx(expected[evo_flag][stat], abs=1e-5), (estimate, evo_flag, stat)


def test_no_alignment_and_time_tolerance(shared_dir):
    folder = trajectories(shared_dir)
    gt, estimate = folder / "freiburg1_xyz-groundtruth.txt", folder / "freiburg1_xyz-ORB_kf_mono.txt"
    plain = json.loads(run_cli("ate", str(gt), str(estimate), "--align", "none").stdout)
    assert plain["scale"] == 1.0 and plain["rmse"] > 0.1  # ORB's keyframes start at the origin, the mocap does not
    strict = json.loads(run_cli("ate", str(gt), str(estimate), "--max-diff", "0.002").stdout)
    assert 3 <= strict["pairs"] < 32


def test_missing_file_exits_2_naming_it(tmp_path, shared_dir):
    gt = trajectories(shared_dir) / "freiburg1_xyz-groundtruth.txt"
    missing = tmp_path / "nowhere.txt"
    result = run_cli("ate", str(gt), str(missing), check=False)
    assert result.returncode == 2 and result.stdout == ""
    assert str(missing) in result.stderr and "does not exist" in result.stderr
    result = run_cli("ate", str(tmp_path), str(gt), check=False)
    assert result.returncode == 2 and str(tmp_path) in result.stderr


def test_malformed_line_exits_2_naming_file_and_line(tmp_path, shared_dir):
    gt = trajectories(shared_dir) / "freiburg1_xyz-groundtruth.txt"
    bad = tmp_path / "est.txt"
    bad.write_text("1305031102.16 1 2 3 0 0 0 1\n1305031102.19 1 2 oops 0 0 0 1\n")
    result = run_cli("ate", str(gt), str(bad), check=False)
    assert result.returncode == 2 and f"{bad}:2" in result.stderr and "not a number" in result.stderr


def test_too_few_matches_exits_2(tmp_path, shared_dir):
    gt = trajectories(shared_dir) / "freiburg1_xyz-groundtruth.txt"
    estimate = tmp_path / "est.txt"
    # two stamps next to ground-truth ones, the third long after the recording
    estimate.write_text("1305031102.1753 1 2 3 0 0 0 1\n1305031102.2753 1 2 4 0 0 0 1\n1405031102.0 0 0 0 0 0 0 1\n")
    result = run_cli("ate", str(gt), str(estimate), check=False)
    assert result.returncode == 2 and result.stdout == ""
    assert "only 2 of the 3 poses" in result.stderr and str(estimate) in result.stderr and str(gt) in result.stderr


def test_unknown_alignment_is_rejected(shared_dir):
    gt = trajectories(shared_dir) / "freiburg1_xyz-groundtruth.txt"
    result = run_cli("ate", str(gt), str(gt), "--align", "sim2", check=False)
    assert result.returncode == 2 and "invalid choice" in result.stderr
