"""The domain side of the engine's hooks (see :mod:`ggd_flow.engine.hooks`): what GGD-SLAM's
pipeline module (``stages``) hands the engine besides its stages.

* :data:`DATASET_TYPES`: the domain artifact formats, TUM trajectories, torch checkpoints, PLY
  point clouds and text files (the engine itself knows zarr, parquet, JSON and image folders).
* :func:`check_sequence`: a ``sequences:`` entry is checked by :mod:`ggd_flow.io.spec`, the one
  place that knows the source kinds and their keys.
* :func:`set_threads`: the engine's thread share reaches torch.

Glue, not algorithm code: this module and ``stages/`` are the only library code that imports both
``ggd_flow.engine`` and the algorithm packages (docs/ARCHITECTURE.md, "Import rules").
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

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
    """A 3D Gaussian Splatting PLY in the standard layout, read and written by :mod:`ggd_flow.mapping.ply`.

    ``load()`` gives the decoded arrays ``{means [N, 3], colors_rgb [N, 3], opacities [N], scales [N, 3],
    quats [N, 4]}``; ``save`` takes the same keys (numpy arrays or tensors).
    """

    type_name = "ply"

    def load(self):
        from ggd_flow.mapping.ply import read_gaussian_ply

        return read_gaussian_ply(self.filepath)

    def save(self, data: dict) -> None:
        from ggd_flow.mapping.ply import write_gaussian_ply

        arrays = {name: value.detach().cpu().numpy() if hasattr(value, "detach") else value for name, value in data.items()}
        self.filepath.parent.mkdir(parents=True, exist_ok=True)
        write_gaussian_ply(self.filepath, **arrays)

    def describe(self) -> dict:
        out = super().describe()
        if self.exists():
            out["gaussians"] = len(self.load()["means"])
        return out


class TextDataset(Dataset):
    """A UTF-8 text file (the report's HTML and Markdown): ``load()`` gives the text, ``save`` takes it."""

    type_name = "text"

    def load(self) -> str:
        return self.filepath.read_text(encoding="utf-8")

    def save(self, data: str) -> None:
        self.filepath.parent.mkdir(parents=True, exist_ok=True)
        self.filepath.write_text(data, encoding="utf-8")

    def describe(self) -> dict:
        out = super().describe()
        if self.exists():
            out["characters"] = len(self.load())
        return out


DATASET_TYPES: dict[str, type[Dataset]] = {cls.type_name: cls for cls in (TumTrajectoryDataset, TorchDataset, PlyDataset, TextDataset)}


def check_sequence(name: str, entry: dict, folder: Path) -> dict:
    """The engine's sequence hook: :func:`ggd_flow.io.spec.check_catalog_entry`."""
    from ggd_flow.io.spec import check_catalog_entry

    return check_catalog_entry(name, entry, folder)


_DEFAULT_THREADS: list[int] = []
"""torch's intra-op thread count as this process found it before the first step."""


def set_threads(count: int) -> None:
    """The engine's thread hook: ``count`` intra-op threads for torch; 0: the process's default (the map stage sets
    one thread for its rasteriser, which must not carry over to the steps after it)."""
    import torch

    if not _DEFAULT_THREADS:
        _DEFAULT_THREADS.append(torch.get_num_threads())
    torch.set_num_threads(count or _DEFAULT_THREADS[0])
