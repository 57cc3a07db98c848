"""Depth maps a user computed elsewhere (Metric3D, Depth Anything, a sensor), for ``depth_prior: external``.

Two layouts are read: a zarr array ``[N, H, W]`` float (metres, 0 = unknown) in the order of
``frames.zarr``, or a folder of TUM-style 16-bit PNGs (depth x 5000) named after each frame's
source image (``rgb/1305031102.175304.png`` -> ``FOLDER/1305031102.175304.png``). Maps of another
size are resized to the frames' size (nearest neighbour, so no depth is invented across edges).
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from ggd_flow.errors import InputDataError
from ggd_flow.io.images import read_depth_png


def external_depth_frames(path: Path, source_files: list[str], frame_hw: tuple[int, int]) -> Iterator[np.ndarray]:
    """One ``[H, W] float32`` depth map (metres, 0 unknown) per frame, in frame order."""
    path = Path(path)
    if not path.exists():
        raise InputDataError(f"tracking.depth_prior_path {path} does not exist; point it at a zarr array or a folder of depth PNGs")
    if path.suffix == ".zarr" or (path / "zarr.json").exists():
        import zarr

        array = zarr.open_array(str(path), mode="r")
        if array.ndim != 3 or array.shape[0] != len(source_files):
            raise InputDataError(
                f"{path} is {tuple(array.shape)}; an external depth array must be [N, H, W] with N = {len(source_files)} frames"
            )
        for index in range(array.shape[0]):
            yield _to_size(np.asarray(array[index], np.float32), frame_hw)
        return
    for index, source in enumerate(source_files):
        file = path / f"{Path(source).stem}.png"
        if not file.is_file():
            raise InputDataError(f"{file} is missing: external depth needs one PNG per frame, named like the frame's image", frame=index)
        yield _to_size(read_depth_png(file, frame=index), frame_hw)


def _to_size(depth: np.ndarray, frame_hw: tuple[int, int]) -> np.ndarray:
    """``depth [h, w]`` -> ``[H, W]``; unknown and non-finite values become 0."""
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)
    if depth.shape != tuple(frame_hw):
        depth = cv2.resize(depth, frame_hw[::-1], interpolation=cv2.INTER_NEAREST_EXACT)
    return depth
