"""ATE against evo 1.38.1's numbers, timestamp association, synthetic trajectories."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ggd_flow.errors import InputDataError
from ggd_flow.geometry import pose_from_tum, quat_to_rotation
from ggd_flow.io.tum import parse_trajectory_file
from ggd_flow.metrics.trajectory import absolute_trajectory_error, associate_timestamps, evaluate_trajectory, path_length

EVO_FLAGS = {"-a": "se3", "-as": "sim3"}


def read_tum(path):
    timestamps, rows = parse_trajectory_file(path)
    return timestamps, pose_from_tum(rows)


def synthetic(count: int = 40, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A wavy camera path, (timestamps [count], poses [count, 4, 4])."""
    rng = np.random.default_rng(seed)
    t = np.arange(count) / 30.0
    poses = np.tile(np.eye(4), (count, 1, 1))
    poses[:, :3, 3] = np.column_stack([np.sin(t), 0.3 * np.cos(2 * t), 0.5 * t]) + rng.normal(scale=1e-3, size=(count, 3))
    poses[:, :3, :3] = quat_to_rotation(np.column_stack([0.1 * np.sin(t), 0.05 * t, np.zeros(count), np.ones(count)]))
    return 1000.0 + t, poses


def test_reproduces_evo_ape(shared_dir):
    folder = shared_dir / "data" / "trajectories"
    reference = json.loads((folder / "reference_ape.json").read_text())
    ground_truth = read_tum(folder / "freiburg1_xyz-groundtruth.txt")
    cases = {key: value for key, value in reference.items() if " vs " in key}
    assert len(cases) == 2
    for key, by_flag in cases.items():
        estimate = read_tum(folder / key.split(" vs ")[0])
        for flag, align in EVO_FLAGS.items():
            result = evaluate_trajectory(ground_truth, estimate, align)
            for stat in ("rmse", "mean", "median", "std", "min", "max"):
                assert result[stat] == pytest.approx(by_flag[flag][stat], abs=1e-5), (key, flag, stat)
            assert result["sse"] == pytest.approx(by_flag[flag]["sse"], abs=1e-5)
            assert result["align"] == align and result["errors"].shape == (result["pairs"],)
            assert (result["scale"] == 1.0) == (align == "se3")


def test_keyframe_trajectory_matches_every_pose(shared_dir):
    folder = shared_dir / "data" / "trajectories"
    ground_truth = read_tum(folder / "freiburg1_xyz-groundtruth.txt")
    estimate = read_tum(folder / "freiburg1_xyz-ORB_kf_mono.txt")
    ref_idx, est_idx = associate_timestamps(ground_truth[0], estimate[0])
    assert np.array_equal(est_idx, np.arange(len(estimate[0])))
    assert len(np.unique(ref_idx)) == len(ref_idx)
    assert np.all(np.abs(ground_truth[0][ref_idx] - estimate[0][est_idx]) <= 0.01)


def test_association_follows_evo():
    reference = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    # closest within 0.01; 0.25 is equally far from 0.2 and 0.3 but out of range; 0.5 is past the end
    estimate = np.array([0.004, 0.195, 0.25, 0.301, 0.5])
    ref_idx, est_idx = associate_timestamps(reference, estimate)
    assert ref_idx.tolist() == [0, 2, 3] and est_idx.tolist() == [0, 1, 3]
    # a tie goes to the earlier stamp, as in evo (values exact in binary)
    ref_idx, est_idx = associate_timestamps(np.array([0.0, 0.5, 2.0, 3.0]), np.array([0.25, 2.0]), max_difference=0.25)
    assert ref_idx.tolist() == [0, 2] and est_idx.tolist() == [0, 1]
    # the estimate is longer: each reference stamp looks for its closest estimate stamp instead
    ref_idx, est_idx = associate_timestamps(np.array([0.1, 0.2]), np.array([0.0, 0.095, 0.1, 0.15, 0.205]))
    assert ref_idx.tolist() == [0, 1] and est_idx.tolist() == [2, 4]
    # unsorted stamps: evo's linear search gives the same pairs
    ref_idx, est_idx = associate_timestamps(np.array([0.3, 0.0, 0.1, 0.2, 0.4]), np.array([0.004, 0.195, 0.301]))
    assert ref_idx.tolist() == [1, 3, 0] and est_idx.tolist() == [0, 1, 2]
    empty = associate_timestamps(np.zeros(0), np.array([1.0]))
    assert empty[0].shape == (0,) and empty[1].shape == (0,)


def test_identical_trajectories_have_zero_error():
    timestamps, poses = synthetic()
    for align in ("se3", "sim3", "none"):
        result = evaluate_trajectory((timestamps, poses), (timestamps, poses.copy()), align)
        assert result["pairs"] == len(timestamps)
        assert result["rmse"] < 1e-12 and result["max"] < 1e-12
        assert result["scale"] == pytest.approx(1.0)


def test_sim3_copy_is_aligned_away_and_scale_recovered():
    timestamps, poses = synthetic(seed=1)
    rotation = quat_to_rotation(np.array([0.3, -0.2, 0.5, 0.8]))
    scale, offset = 0.37, np.array([2.0, -1.0, 0.5])
    moved = poses.copy()
    moved[:, :3, :3] = rotation @ poses[:, :3, :3]
    moved[:, :3, 3] = scale * poses[:, :3, 3] @ rotation.T + offset
    sim3 = evaluate_trajectory((timestamps, poses), (timestamps, moved), "sim3")
    assert sim3["rmse"] < 1e-10
    assert sim3["scale"] == pytest.approx(1.0 / scale, rel=1e-9)  # maps the estimate onto the reference
    se3 = evaluate_trajectory((timestamps, poses), (timestamps, moved), "se3")
    assert se3["rmse"] > 0.05 and se3["scale"] == 1.0
    none = absolute_trajectory_error(poses, moved, "none")
    assert none["rmse"] > 1.0


def test_statistics_are_evo_definitions():
    reference = np.tile(np.eye(4), (4, 1, 1))
    estimate = reference.copy()
    estimate[:, 0, 3] = [0.0, 1.0, 2.0, 4.0]  # errors 0, 1, 2, 4 without alignment
    result = absolute_trajectory_error(reference, estimate, "none")
    assert result["errors"].tolist() == [0.0, 1.0, 2.0, 4.0]
    assert result["rmse"] == pytest.approx(np.sqrt(21 / 4)) and result["sse"] == pytest.approx(21.0)
    assert result["mean"] == pytest.approx(1.75) and result["median"] == pytest.approx(1.5)
    assert result["std"] == pytest.approx(np.std([0, 1, 2, 4]))  # population, ddof 0
    assert (result["min"], result["max"], result["pairs"]) == (0.0, 4.0, 4)


def test_too_few_matched_pairs_raise_a_clear_error():
    timestamps, poses = synthetic()
    with pytest.raises(InputDataError, match=r"only 2 of the 2 poses of est\.txt match a pose of gt\.txt within 0\.01 s"):
        evaluate_trajectory((timestamps, poses), (timestamps[:2], poses[:2]), reference_name="gt.txt", estimate_name="est.txt")
    with pytest.raises(InputDataError, match="only 0 of"):
        evaluate_trajectory((timestamps, poses), (timestamps + 5.0, poses))
    with pytest.raises(ValueError, match="align must be one of"):
        absolute_trajectory_error(poses, poses, "sim2")


def test_collinear_estimate_cannot_be_aligned():
    timestamps, poses = synthetic()
    line = poses.copy()
    line[:, :3, 3] = np.outer(np.arange(len(timestamps)), [1.0, 0.0, 0.0])
    with pytest.raises(InputDataError, match="cannot align the estimated trajectory to the reference trajectory: .*collinear"):
        evaluate_trajectory((timestamps, poses), (timestamps, line), "sim3")


def test_path_length():
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, :3, 3] = [[0, 0, 0], [3, 4, 0], [3, 4, 1]]
    assert path_length(poses) == pytest.approx(6.0)
    assert path_length(poses[:1]) == 0.0
