"""Decoding, undistortion and resizing of frames, depth maps and masks.

Frames are stored undistorted at the artifact's size. :class:`FrameRectifier` does both steps
for one camera: undistortion at the original size keeping K (OpenCV remap), then resizing, with
K scaled by :func:`ggd_flow.geometry.scale_intrinsics` (OpenCV's resize uses the same pixel-centre
convention). Colour uses bilinear undistortion and area resizing (no aliasing when shrinking);
depth and masks use nearest neighbour in both steps, so no value is invented across an edge.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.geometry import TUM_DEPTH_SCALE, scale_intrinsics
from ggd_flow.io.camera import CameraModel

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def _decode(path: Path, flags: int, what: str, frame: int | None) -> np.ndarray:
    import cv2

    if not path.is_file():
        raise InputDataError(f"{what} {path} does not exist; restore it, fix its list entry, or set ingest.skip_bad_frames", frame=frame)
    image = cv2.imread(str(path), flags)
    if image is None or image.size == 0:
        raise InputDataError(
            f"{what} {path} cannot be decoded (corrupt or not an image); replace it, or set ingest.skip_bad_frames to drop it",
            frame=frame,
        )
    return image


def read_color_image(path: Path, frame: int | None = None) -> np.ndarray:
    """An 8-bit colour image as ``[H, W, 3]`` uint8 RGB (grey images are replicated)."""
    import cv2

    image = _decode(path, cv2.IMREAD_UNCHANGED, "image", frame)
    if image.dtype != np.uint8:
        raise InputDataError(f"image {path} is {image.dtype}, expected 8-bit colour; convert it to 8-bit PNG/JPEG", frame=frame)
    if image.ndim == 2:
        return np.repeat(image[..., None], 3, axis=2)
    if image.shape[2] == 4:
        image = image[..., :3]
    return np.ascontiguousarray(image[..., ::-1])


def read_depth_png(path: Path, frame: int | None = None, scale: float = TUM_DEPTH_SCALE) -> np.ndarray:
    """A 16-bit depth PNG as ``[H, W]`` float32 metres (stored value / ``scale``; 0 = no depth)."""
    import cv2

    depth = _decode(path, cv2.IMREAD_UNCHANGED, "depth image", frame)
    if depth.ndim != 2 or depth.dtype != np.uint16:
        raise InputDataError(
            f"depth image {path} is {depth.dtype} with shape {depth.shape}; TUM depth is single-channel 16-bit PNG (metres * 5000)",
            frame=frame,
        )
    return depth.astype(np.float32) / np.float32(scale)


def read_mask_png(path: Path, frame: int | None = None) -> np.ndarray:
    """A moving-object mask as ``[H, W]`` bool: grey value > 127 (255 = moving); for colour or
    palette masks (DAVIS 2017 style) any non-black pixel."""
    import cv2

    mask = _decode(path, cv2.IMREAD_UNCHANGED, "mask", frame)
    if mask.ndim == 3:
        return np.any(mask[..., :3] > 0, axis=2)
    return mask > (127 if mask.dtype == np.uint8 else 32767)


def target_size(original_size: tuple[int, int], resolution: int | tuple[int, int] | None) -> tuple[int, int]:
    """Stored ``(height, width)``: ``resolution`` is the long side in pixels (aspect kept, short
    side rounded; smaller footage is not enlarged), an explicit ``(height, width)``, or None for
    the original size."""
    height, width = (int(s) for s in original_size)
    if resolution is None:
        return height, width
    if isinstance(resolution, (tuple, list)):
        return int(resolution[0]), int(resolution[1])
    scale = min(1.0, float(resolution) / max(height, width))
    return max(1, int(round(height * scale))), max(1, int(round(width * scale)))


class FrameRectifier:
    """Undistorts and resizes the images of one camera to the stored size."""

    def __init__(self, camera: CameraModel, out_size: tuple[int, int]):
        import cv2

        if camera.size is None:
            raise ValueError("the camera needs its image size (CameraModel.with_size) before rectifying")
        self.camera = camera
        self.in_size = camera.size
        self.out_size = (int(out_size[0]), int(out_size[1]))
        if min(self.out_size) < 8:
            raise CatalogError(f"ingest.resolution gives a {self.out_size} image; use at least 8 pixels per side")
        height, width = self.in_size
        self._maps = None
        undistorted_k = camera.intrinsics()
        if camera.has_distortion:
            # The one rule for invalid pixels: undistort into the largest pinhole view in which every pixel
            # has image data (OpenCV's alpha = 0), so no stage ever sees the black, curved borders that
            # keeping the original K leaves.
            distortion = np.asarray(camera.distortion, np.float64)
            undistorted_k, _ = cv2.getOptimalNewCameraMatrix(camera.intrinsics(), distortion, (width, height), 0, (width, height))
            # Remap tables for the original size: undistorted pixel -> distorted source pixel.
            self._maps = cv2.initUndistortRectifyMap(
                camera.intrinsics(), distortion, None, undistorted_k, (width, height), cv2.CV_32FC1
            )
        self.undistorted_intrinsics = np.asarray(undistorted_k, np.float64)
        """K ``[3, 3]`` of the undistorted images at the original size (the camera's K without distortion)."""
        self.intrinsics = scale_intrinsics(self.undistorted_intrinsics, self.out_size[1] / width, self.out_size[0] / height)
        """K ``[3, 3]`` of the stored (undistorted, resized) images."""

    def _check(self, image: np.ndarray) -> None:
        assert image.shape[:2] == self.in_size, f"image is {image.shape[:2]}, the rectifier was built for {self.in_size}"

    def color(self, image: np.ndarray) -> np.ndarray:
        """image: [H, W, 3] uint8 -> [h, w, 3] uint8 (undistorted, resized)."""
        import cv2

        self._check(image)
        if self._maps is not None:
            image = cv2.remap(image, *self._maps, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        if image.shape[:2] != self.out_size:
            shrinking = self.out_size[0] < self.in_size[0] or self.out_size[1] < self.in_size[1]
            image = cv2.resize(image, self.out_size[::-1], interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)
        return image

    def nearest(self, image: np.ndarray) -> np.ndarray:
        """image: [H, W] (float32 depth or bool mask) -> [h, w] same dtype, nearest neighbour only."""
        import cv2

        self._check(image)
        dtype = image.dtype
        work = image.astype(np.uint8) if dtype == np.bool_ else image
        if self._maps is not None:
            work = cv2.remap(work, *self._maps, interpolation=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
        if work.shape[:2] != self.out_size:
            work = cv2.resize(work, self.out_size[::-1], interpolation=cv2.INTER_NEAREST_EXACT)
        return work.astype(dtype)
