"""Frame-chunked zarr v3 arrays: the on-disk layout every array artifact shares.

Both the engine (``ZarrDataset.save``) and the library writers that stream frame by frame
(``ggd_flow.io.ingest``) create arrays here, so neither needs the other: this module imports
nothing from ``ggd_flow``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


def frame_chunks(shape: tuple[int, ...]) -> tuple[int, ...]:
    """Chunk by frame: one chunk holds one frame (the first axis) in full."""
    if len(shape) == 0:
        return ()
    return (1,) + tuple(int(s) for s in shape[1:]) if len(shape) > 1 else (max(1, int(shape[0])),)


def create_zarr_array(path: Path, name: str | None, shape: tuple[int, ...], dtype: Any, attrs: dict | None = None,
                      dimension_names: tuple[str, ...] | None = None):
    """Create an empty frame-chunked zarr array to be filled frame by frame.

    ``name=None`` makes the store itself the array (``frames.zarr``); a name creates (or adds to)
    a group at ``path``. ``dimension_names`` (zarr v3 metadata, one per axis: ``("frame", "y", "x")``)
    let xarray and other readers label the axes; ``attrs`` should say what a value means (``units``,
    ``range``, ``meaning`` of 1 / True) so that a reader without our docs understands the array.
    """
    import zarr

    if dimension_names is not None and len(dimension_names) != len(shape):
        raise ValueError(f"dimension_names {dimension_names} do not match the {len(shape)} axes of shape {shape}")
    chunks = frame_chunks(shape)
    options = {"shape": shape, "chunks": chunks, "dtype": dtype, "fill_value": 0, "dimension_names": dimension_names}
    if name is None:
        array = zarr.create_array(str(path), zarr_format=3, **options)
    else:
        array = zarr.open_group(str(path), mode="a", zarr_format=3).create_array(name, **options)
    if attrs:
        array.attrs.update(attrs)
    return array
