"""Dataset types of the catalog: one class per on-disk format, with Kedro's contract.

The engine knows the generic formats only (zarr, parquet, JSON, image folders); a pipeline module
registers its domain formats by subclassing :class:`Dataset` (see :mod:`ggd_flow.engine.hooks`).
Each dataset knows its ``filepath`` and implements ``load()``, ``save(data)``, ``exists()`` and
``describe()``. ``save`` writes to the path the dataset was built with; the engine builds the
dataset on a temporary path and renames it into place, so ``save`` itself need not be atomic.

Heavy libraries (zarr, pyarrow, pandas, cv2) are imported inside the methods so that the
CLI starts fast for ``status`` and no-op runs.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ggd_flow.zarr_arrays import create_zarr_array, frame_chunks

__all__ = ["DATASET_TYPES", "Dataset", "ImageFolderDataset", "JsonDataset", "ParquetDataset", "ZarrDataset", "create_zarr_array", "frame_chunks"]


@dataclass
class Dataset:
    """Base class: a typed artifact at ``filepath``."""

    filepath: Path
    options: dict = field(default_factory=dict)
    type_name: ClassVar[str] = ""

    def load(self) -> Any:
        raise NotImplementedError

    def save(self, data: Any) -> None:
        raise NotImplementedError

    def exists(self) -> bool:
        return self.filepath.exists()

    def describe(self) -> dict:
        return {"type": self.type_name, "filepath": str(self.filepath), "exists": self.exists()}

    def remove(self) -> None:
        if self.filepath.is_dir():
            shutil.rmtree(self.filepath)
        elif self.filepath.exists():
            self.filepath.unlink()


class ZarrDataset(Dataset):
    """A zarr v3 store: a single array (``frames.zarr``) or a group of arrays (``masks``).

    ``load()`` opens it read-only and lazily (zarr ``Array`` or ``Group``). ``save`` takes a numpy
    array or a dict ``{name: array}`` plus optional ``attrs``; stages that stream frame by frame
    create arrays with :func:`create_zarr_array` (from :mod:`ggd_flow.zarr_arrays`, re-exported
    here) on the output path instead.
    """

    type_name = "zarr"

    def load(self):
        import zarr

        return zarr.open(str(self.filepath), mode="r")

    def save(self, data: Any, attrs: dict | None = None) -> None:
        import zarr

        if isinstance(data, dict):
            group = zarr.open_group(str(self.filepath), mode="w", zarr_format=3)
            for name, array in data.items():
                array = np.asarray(array)
                group.create_array(name, data=array, chunks=frame_chunks(array.shape))
            if attrs:
                group.attrs.update(attrs)
        else:
            array = np.asarray(data)
            out = zarr.create_array(str(self.filepath), data=array, chunks=frame_chunks(array.shape), zarr_format=3)
            if attrs:
                out.attrs.update(attrs)

    def describe(self) -> dict:
        out = super().describe()
        if not self.exists():
            return out
        node = self.load()
        arrays = [("", node)] if hasattr(node, "shape") else sorted(node.arrays())
        out["attributes"] = dict(node.attrs)
        out["arrays"] = {}
        for name, array in arrays:
            out["arrays"][name or "/"] = {
                "shape": list(array.shape),
                "dtype": str(array.dtype),
                "chunks": list(array.chunks),
                "codecs": [type(c).__name__ for c in (array.compressors or ())],
                "attributes": dict(array.attrs) if name else {},
            }
        return out


class ParquetDataset(Dataset):
    """A table. ``load()`` gives a pandas DataFrame; ``save`` takes a DataFrame, a pyarrow Table or a
    dict of equal-length columns. Key-value ``metadata`` (strings) can be stored in the schema."""

    type_name = "parquet"

    def load(self):
        import pyarrow.parquet as pq

        return pq.read_table(self.filepath).to_pandas()

    def save(self, data: Any, metadata: dict | None = None) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        if isinstance(data, pa.Table):
            table = data
        elif isinstance(data, dict):
            table = pa.table({k: np.asarray(v) for k, v in data.items()})
        else:
            table = pa.Table.from_pandas(data, preserve_index=False)
        if metadata:
            merged = dict(table.schema.metadata or {})
            merged.update({str(k).encode(): json.dumps(v).encode() for k, v in metadata.items()})
            table = table.replace_schema_metadata(merged)
        self.filepath.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, self.filepath)

    def describe(self) -> dict:
        out = super().describe()
        if not self.exists():
            return out
        import pyarrow.parquet as pq

        meta = pq.read_metadata(self.filepath)
        out["rows"] = meta.num_rows
        out["schema"] = str(pq.read_schema(self.filepath)).split("\n-- schema metadata")[0]
        return out


class JsonDataset(Dataset):
    """A JSON document (dict or list)."""

    type_name = "json"

    def load(self):
        return json.loads(self.filepath.read_text())

    def save(self, data: Any) -> None:
        self.filepath.parent.mkdir(parents=True, exist_ok=True)
        self.filepath.write_text(json.dumps(data, indent=2, sort_keys=True, default=_json_default))


def _json_default(value: Any):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot store {type(value).__name__} in JSON")


class ImageFolderDataset(Dataset):
    """A folder of 8-bit PNG images ``%05d.png``: ``save`` takes an iterable of ``[H, W(, 3)]``
    uint8 arrays (RGB), ``load()`` gives the sorted list of image paths."""

    type_name = "image_folder"

    def load(self):
        return sorted(self.filepath.glob("*.png"))

    def save(self, data: Any) -> None:
        import cv2

        self.filepath.mkdir(parents=True, exist_ok=True)
        for index, image in enumerate(data):
            image = np.asarray(image)
            if image.ndim == 3:
                image = image[..., ::-1]
            cv2.imwrite(str(self.filepath / f"{index:05d}.png"), image)

    def describe(self) -> dict:
        out = super().describe()
        if self.exists():
            out["images"] = len(self.load())
        return out


DATASET_TYPES: dict[str, type[Dataset]] = {cls.type_name: cls for cls in (ZarrDataset, ParquetDataset, JsonDataset, ImageFolderDataset)}
"""The generic types. A pipeline module adds its domain types (trajectories, checkpoints, point
clouds) through its ``DATASET_TYPES`` (see :mod:`ggd_flow.engine.hooks`)."""
