"""The domain side of the engine's hooks (see :mod:`ggd_flow.engine.hooks`): what GGD-SLAM's
pipeline module (``stages``) hands the engine besides its stages.

* :data:`DATASET_TYPES`: the domain artifact formats, TUM trajectories, torch checkpoints and PLY
  point clouds (the engine itself knows zarr, parquet, JSON and image folders).
* :func:`check_sequence`: a ``sequences:`` entry is checked by :mod:`ggd_flow.io.spec`, the one
  place that knows the source kinds and their keys.
* :func:`set_threads`: the engine's thread share reaches torch.

Glue, not algorithm code: this module and ``stages/`` are the only library code that imports both
``ggd_flow.engine`` and the algorithm packages (docs/ARCHITECTURE.md, "Import rules").
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ggd_flow.engine.datasets import Dataset


class TumTrajectoryDataset(Dataset):
    """A TUM trajectory file ``timestamp tx ty tz qx qy qz qw`` (camera-to-world).

    ``load()`` gives ``(timestamps [N] float64, poses [N, 4, 4] float64)``; ``save`` takes the same.
    Read and written by :mod:`ggd_flow.io.poses`.
    """

    type_name = "tum_trajectory"

    def load(self):
        from ggd_flow.io.poses import read_poses

        return read_poses(self.filepath)

    def save(self, data: Any) -> None:
        from ggd_flow.io.poses import write_poses

        timestamps, poses = data
        write_poses(self.filepath, timestamps, poses)

    def describe(self) -> dict:
        out = super().describe()
        if self.exists():
            out["poses"] = len(self.load()[0])
        return out


class TorchDataset(Dataset):
    """A ``torch.save`` file of plain containers and tensors, loaded with ``weights_only=True``."""

    type_name = "torch"

    def load(self):
        import torch

        return torch.load(self.filepath, map_location="cpu", weights_only=True)

    def save(self, data: Any) -> None:
        import torch

        self.filepath.parent.mkdir(parents=True, exist_ok=True)
        torch.save(data, self.filepath)


class PlyDataset(Dataset):
    """A binary little-endian PLY point/Gaussian cloud: ``dict[str, array [N]]`` of float32 properties."""

    type_name = "ply"

    def load(self):
        with open(self.filepath, "rb") as handle:
            names, count = [], 0
            while (line := handle.readline().decode("ascii").strip()) != "end_header":
                parts = line.split()
                if parts[:2] == ["element", "vertex"]:
                    count = int(parts[2])
                elif parts[:1] == ["property"]:
                    names.append(parts[2])
            data = np.frombuffer(handle.read(), dtype=np.float32).reshape(count, len(names))
        return {name: data[:, i].copy() for i, name in enumerate(names)}

    def save(self, data: dict) -> None:
        names = list(data)
        columns = np.stack([np.asarray(data[n], np.float32) for n in names], axis=1)
        header = ["ply", "format binary_little_endian 1.0", f"element vertex {columns.shape[0]}"]
        header += [f"property float {n}" for n in names] + ["end_header", ""]
        self.filepath.parent.mkdir(parents=True, exist_ok=True)
        with open(self.filepath, "wb") as handle:
            handle.write("\n".join(header).encode("ascii"))
            handle.write(np.ascontiguousarray(columns).tobytes())


DATASET_TYPES: dict[str, type[Dataset]] = {cls.type_name: cls for cls in (TumTrajectoryDataset, TorchDataset, PlyDataset)}


def check_sequence(name: str, entry: dict, folder: Path) -> dict:
    """The engine's sequence hook: :func:`ggd_flow.io.spec.check_catalog_entry`."""
    from ggd_flow.io.spec import check_catalog_entry

    return check_catalog_entry(name, entry, folder)


def set_threads(count: int) -> None:
    """The engine's thread hook: ``count`` intra-op threads for torch."""
    import torch

    torch.set_num_threads(count)
