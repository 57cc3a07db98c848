"""The real pipeline's hooks (ggd_flow.pipeline through ``stages``): sequence checks by
ggd_flow.io.spec, the domain dataset types, the thread setting; and the pose-table pair."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ggd_flow import pipeline as domain
from ggd_flow.engine.catalog import load_catalog
from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.geometry import pose_from_tum
from ggd_flow.io.poses import POSE_COLUMNS, pose_columns, poses_from_columns, read_poses, write_poses

ROOT = Path(__file__).resolve().parents[1]


def trajectory(count: int = 4) -> tuple[np.ndarray, np.ndarray]:
    angles = np.linspace(0.0, 0.6, count)
    rows = np.stack([0.1 * angles, np.sin(angles), 1.0 + angles, 0 * angles, 0 * angles, np.sin(angles / 2), np.cos(angles / 2)], 1)
    return 100.0 + np.arange(count) / 30.0, pose_from_tum(rows)


def load_with(tmp_path: Path, text: str):
    extra = tmp_path / "extra.yaml"
    extra.write_text(text)
    return load_catalog([ROOT / "catalog.yaml", extra], data_dir=tmp_path / "data")


@pytest.mark.parametrize(
    "text, message",
    [
        ("sequences:\n  bad: {path: /x}\n", r"extra\.yaml: catalog sequence 'bad': key 'source' is None; use one of"),
        ("sequences:\n  bad: {source: tum}\n", "catalog sequence 'bad': source 'tum' needs key 'path'"),
        ("sequences:\n  bad: {source: kinect, path: x}\n", "key 'source' is 'kinect'"),
        ("sequences:\n  bad: {source: tum, path: x, fps: 30}\n", "key 'fps' is not used by source 'tum'"),
    ],
)
def test_io_spec_checks_sequences_when_the_catalog_loads(tmp_path, text, message):
    with pytest.raises(CatalogError, match=message):
        load_with(tmp_path, text)


def test_relative_paths_resolve_against_the_declaring_file(tmp_path):
    catalog = load_with(tmp_path, "sequences:\n  s: {source: tum, path: raw/s, camera: cams/c.yaml}\n  k: {source: tum, path: '~/k', camera: freiburg1}\n")
    assert catalog.sequences["s"]["path"] == str(tmp_path / "raw" / "s")
    assert catalog.sequences["s"]["camera"] == str(tmp_path / "cams" / "c.yaml")
    assert catalog.sequences["k"]["path"] == str(Path("~/k").expanduser()) and catalog.sequences["k"]["camera"] == "freiburg1"


def test_domain_dataset_types_round_trip(tmp_path):
    stamps, poses = trajectory()
    traj = domain.TumTrajectoryDataset(tmp_path / "traj.txt")
    traj.save((stamps, poses))
    loaded_stamps, loaded = traj.load()
    assert np.allclose(loaded_stamps, stamps) and np.allclose(loaded, poses, atol=1e-6) and traj.describe()["poses"] == 4
    checkpoint = domain.TorchDataset(tmp_path / "m.pt")
    import torch

    checkpoint.save({"w": torch.ones(2), "name": "x"})
    assert checkpoint.load()["name"] == "x"
    ply = domain.PlyDataset(tmp_path / "g.ply")
    means = np.arange(12.0).reshape(4, 3)
    ply.save({"means": torch.as_tensor(means), "colors_rgb": np.full((4, 3), 0.25), "opacities": np.full(4, 0.5),
              "scales": np.full((4, 3), 0.01), "quats": np.tile([1.0, 0, 0, 0], (4, 1))})
    loaded = ply.load()
    assert np.allclose(loaded["means"], means) and np.allclose(loaded["opacities"], 0.5) and ply.describe()["gaussians"] == 4
    catalog = load_catalog([ROOT / "catalog.yaml"], data_dir=tmp_path)
    assert isinstance(catalog.dataset("trajectory", "s"), domain.TumTrajectoryDataset)
    assert isinstance(catalog.dataset("gmm_model", None), domain.TorchDataset)


def test_thread_hook_sets_torch_threads():
    import torch

    before = torch.get_num_threads()
    try:
        hooks = load_catalog([ROOT / "catalog.yaml"]).hooks
        hooks.give_threads(1)
        assert torch.get_num_threads() == 1
        torch.set_num_threads(3)  # a step that set its own count (e.g. mapping.threads=3)
        hooks.give_threads(0)  # the next step of the same process gets the default back
        assert torch.get_num_threads() == before
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize("name", ["gt_poses.parquet", "trajectory.txt"])
def test_pose_tables_round_trip_in_either_format(tmp_path, name):
    stamps, poses = trajectory()
    path = write_poses(tmp_path / "sub" / name, stamps, poses)
    loaded_stamps, loaded = read_poses(path)
    np.testing.assert_allclose(loaded_stamps, stamps, atol=1e-6)
    np.testing.assert_allclose(loaded, poses, atol=1e-6)
    if name.endswith(".parquet"):
        table = pd.read_parquet(path)
        assert list(table.columns) == ["index", "timestamp", *POSE_COLUMNS] and table["index"].tolist() == [0, 1, 2, 3]
    else:
        assert path.read_text().startswith("# timestamp tx ty tz qx qy qz qw (camera-to-world)\n")


def test_pose_columns_in_memory_and_a_missing_column(tmp_path):
    stamps, poses = trajectory(3)
    columns = pose_columns(stamps, poses)
    back_stamps, back = poses_from_columns(pd.DataFrame(columns))
    np.testing.assert_array_equal(back_stamps, stamps)
    np.testing.assert_allclose(back, poses, atol=1e-12)
    del columns["qw"]
    with pytest.raises(InputDataError, match=r"lacks the column\(s\) \['qw'\]"):
        poses_from_columns(columns)
