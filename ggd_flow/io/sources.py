"""One reader per source kind. Each lists a sequence's frames (timestamps, files, camera,
ground truth) up front and decodes the images lazily, one frame at a time.

* ``tum`` / ``bonn`` / ``wildslam`` (mocap) / ``toy``: the TUM layout (``rgb.txt``, optional
  ``depth.txt``, ``groundtruth.txt``, ``masks/``); see :func:`open_tum_layout`.
* ``images`` / ``wildslam`` (iPhone): a folder of images (:func:`open_image_folder`).
* ``video``: a video file (:func:`open_video`); ``davis``: the DAVIS layout (:func:`open_davis`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.geometry import pose_from_tum, pose_to_tum
from ggd_flow.io.bonn import bonn_camera_poses
from ggd_flow.io.camera import CAMERA_FILE_NAME, KNOWN_CAMERAS, CameraModel, is_camera_name, resolve_camera
from ggd_flow.io.davis import DAVIS_QUALITY, list_davis_sequence
from ggd_flow.io.images import IMAGE_SUFFIXES, read_color_image, read_depth_png, read_mask_png
from ggd_flow.io.spec import DAVIS_DEFAULT_FPS, SequenceSpec
from ggd_flow.io.tum import associate_nearest, parse_list_file, parse_trajectory_file
from ggd_flow.io.video import iter_video_frames, probe_video

MASKS_FOLDER = "masks"


@dataclass(frozen=True)
class FrameRecord:
    """What the source says about one frame (nothing decoded yet)."""

    timestamp: float
    """Seconds."""
    source_file: str
    """The image file, or ``<video>#<frame number>``."""
    depth_file: Path | None = None
    """Associated depth PNG; None: no depth within the tolerance (stored as 0 = unknown)."""
    mask_file: Path | None = None
    """Ground-truth moving-object mask PNG (when the source has masks)."""


@dataclass
class RawFrame:
    """One decoded frame, or the error that prevented decoding it."""

    position: int
    """Index of the frame in the source's frame list."""
    record: FrameRecord
    color: np.ndarray | None = None
    """[H, W, 3] uint8 RGB, original size and distortion."""
    depth: np.ndarray | None = None
    """[H, W] float32 metres (when the source has depth and this frame has a depth file)."""
    mask: np.ndarray | None = None
    """[H, W] bool, True = moving (when the source has masks)."""
    error: InputDataError | None = None


@dataclass
class SourceSequence:
    """A raw sequence: its frames, camera and ground truth."""

    source: str
    path: Path
    camera: CameraModel | None
    """None: uncalibrated footage (DAVIS), a nominal camera is made from the first frame's size."""
    frames: list[FrameRecord]
    has_depth: bool = False
    has_masks: bool = False
    gt_file: Path | None = None
    gt_timestamps: np.ndarray | None = None
    """[M] float64 seconds of the ground-truth samples."""
    gt_rows: np.ndarray | None = None
    """[M, 7] camera-to-world ``tx ty tz qx qy qz qw`` (source conventions already applied)."""

    def timestamps(self) -> np.ndarray:
        """[N] float64 frame timestamps."""
        return np.array([f.timestamp for f in self.frames], np.float64)

    def _colors(self) -> Iterator[tuple[np.ndarray | None, InputDataError | None]]:
        for position, record in enumerate(self.frames):
            try:
                yield read_color_image(Path(record.source_file), frame=position), None
            except InputDataError as exc:
                yield None, exc

    def iter_frames(self) -> Iterator[RawFrame]:
        """Decode the frames one by one (with their depth and mask)."""
        for position, (record, (color, error)) in enumerate(zip(self.frames, self._colors())):
            raw = RawFrame(position, record, color=color, error=error)
            try:
                if error is None and record.depth_file is not None:
                    raw.depth = read_depth_png(record.depth_file, frame=position)
                if error is None and self.has_masks:
                    raw.mask = read_mask_png(record.mask_file, frame=position)
            except InputDataError as exc:
                raw.error = exc
            yield raw


@dataclass
class VideoSequence(SourceSequence):
    """A video file: frames are decoded in order from the container."""

    video_file: Path | None = None

    def _colors(self) -> Iterator[tuple[np.ndarray | None, InputDataError | None]]:
        decoded = 0
        for decoded, color in enumerate(iter_video_frames(self.video_file), start=1):
            yield color, None
            if decoded == len(self.frames):
                return
        for position in range(decoded, len(self.frames)):
            yield None, InputDataError(f"video {self.video_file}: frame {position} could not be decoded; re-encode the video", frame=position)


def _camera_or_error(camera: CameraModel | None, spec: SequenceSpec, where: Path) -> CameraModel:
    if camera is None:
        raise CatalogError(
            f"sequence '{spec.seq}': unknown camera: no 'camera:' key and no {CAMERA_FILE_NAME} in {where}; "
            f"name a known camera ({', '.join(sorted(KNOWN_CAMERAS))}), write a {CAMERA_FILE_NAME} (see docs/ingest.md), "
            "or, for footage without calibration, write camera: auto (COLMAP's default pinhole)"
        )
    return camera


def _freiburg_from_name(path: Path) -> str | None:
    """TUM sequence folders are named ``rgbd_dataset_freiburgN_...``: the camera is in the name."""
    match = re.search(r"freiburg([123])", path.name)
    return f"freiburg{match.group(1)}" if match else None


def _require_folder(path: Path, what: str) -> None:
    if not path.is_dir():
        raise InputDataError(f"{what} {path} does not exist or is not a folder; fix the sequence's 'path' in the catalog")


def open_tum_layout(spec: SequenceSpec, max_dt: float) -> SourceSequence:
    """A sequence in the TUM RGB-D layout (``tum``, ``bonn``, Wild-SLAM mocap, generated ``toy``).

    Depth is associated with the rgb timestamps (TUM ``associate.py`` rule, ``max_dt``); masks are
    ``masks/<rgb file stem>.png`` in the sequence folder (beside ``rgb/``); ``bonn`` ground truth is converted to camera poses.
    """
    root = spec.path
    _require_folder(root, "sequence folder")
    default_camera = {"bonn": "bonn"}.get(spec.source, _freiburg_from_name(root) if spec.source == "tum" else None)
    camera = _camera_or_error(resolve_camera(spec.camera, root, spec.seq, default=default_camera), spec, root)
    rgb_entries = parse_list_file(root / "rgb.txt")
    if not rgb_entries:
        raise InputDataError(f"{root / 'rgb.txt'} lists no frames; an empty sequence cannot be ingested")
    rgb_times = np.array([e.timestamp for e in rgb_entries])

    depth_files: list[Path | None] = [None] * len(rgb_entries)
    has_depth = (root / "depth.txt").is_file()
    if has_depth:
        depth_entries = parse_list_file(root / "depth.txt")
        matched = associate_nearest(rgb_times, np.array([e.timestamp for e in depth_entries]), max_dt)
        depth_files = [root / depth_entries[j].filename if j >= 0 else None for j in matched]

    has_masks = (root / MASKS_FOLDER).is_dir()
    frames = [
        FrameRecord(
            timestamp=e.timestamp,
            source_file=str(root / e.filename),
            depth_file=depth_files[i],
            mask_file=root / MASKS_FOLDER / f"{Path(e.filename).stem}.png" if has_masks else None,
        )
        for i, e in enumerate(rgb_entries)
    ]

    gt_file = root / "groundtruth.txt"
    gt_times = gt_rows = None
    if gt_file.is_file():
        gt_times, gt_rows = parse_trajectory_file(gt_file)
        if len(gt_times) == 0:
            raise InputDataError(f"{gt_file} has no poses; remove the empty file or restore its content")
        if spec.source == "bonn":
            gt_rows = pose_to_tum(bonn_camera_poses(pose_from_tum(gt_rows)))
    return SourceSequence(
        source=spec.source,
        path=root,
        camera=camera,
        frames=frames,
        has_depth=has_depth,
        has_masks=has_masks,
        gt_file=gt_file if gt_times is not None else None,
        gt_timestamps=gt_times,
        gt_rows=gt_rows,
    )


def _natural_key(name: str) -> list:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


def _image_timestamps(names: list[str], fps: float | None, folder: Path, seq: str) -> list[float]:
    """Timestamps from the frame rate when given, else from names that are times in seconds."""
    if fps is not None:
        return [i / fps for i in range(len(names))]
    try:
        return [float(Path(n).stem) for n in names]
    except ValueError:
        raise CatalogError(
            f"sequence '{seq}': the images in {folder} are not named by timestamp (e.g. '{names[0]}'); "
            "add 'fps: <frames per second>' to the sequence's catalog entry"
        ) from None


def open_image_folder(spec: SequenceSpec) -> SourceSequence:
    """A folder of images (or its ``rgb/`` subfolder) with a ``camera.yaml`` next to them.

    Timestamps: ``index / fps`` when ``fps`` is given, else the file names (``<seconds>.png``).
    """
    root = spec.path
    _require_folder(root, "image folder")
    folder = root / "rgb" if (root / "rgb").is_dir() else root
    camera = _camera_or_error(resolve_camera(spec.camera, root, spec.seq), spec, root)
    images = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
    if not images:
        raise InputDataError(f"image folder {folder} holds no images ({', '.join(IMAGE_SUFFIXES)}); an empty sequence cannot be ingested")
    try:
        images.sort(key=lambda p: float(p.stem))
    except ValueError:
        images.sort(key=lambda p: _natural_key(p.name))
    timestamps = _image_timestamps([p.name for p in images], spec.fps, folder, spec.seq)
    for i in range(1, len(timestamps)):
        if timestamps[i] <= timestamps[i - 1]:
            raise InputDataError(
                f"{images[i]}: timestamp {timestamps[i]:.6f} repeats {images[i - 1].name}; rename the files or give 'fps' in the catalog"
            )
    frames = [FrameRecord(t, str(p)) for t, p in zip(timestamps, images)]
    return SourceSequence(source=spec.source, path=root, camera=camera, frames=frames)


def open_video(spec: SequenceSpec) -> VideoSequence:
    """A video file; timestamps ``index / fps`` (``fps`` key, else the container's frame rate)."""
    path = spec.path
    camera = _camera_or_error(resolve_camera(spec.camera, path.parent, spec.seq), spec, path.parent)
    count, container_fps = probe_video(path)
    if count == 0:
        raise InputDataError(f"video {path} has no decodable frames; an empty sequence cannot be ingested")
    fps = spec.fps or container_fps
    if not fps:
        raise CatalogError(f"sequence '{spec.seq}': video {path} does not state its frame rate; add 'fps: <frames per second>'")
    frames = [FrameRecord(i / fps, f"{path}#{i}") for i in range(count)]
    return VideoSequence(source=spec.source, path=path, camera=camera, frames=frames, video_file=path)


def open_davis(spec: SequenceSpec) -> SourceSequence:
    """One DAVIS sequence with its masks; timestamps ``index / fps`` (24 by default).

    DAVIS has no calibration: without ``camera:`` a nominal pinhole is used (see
    :func:`ggd_flow.io.camera.nominal_camera`); the motion model does not need intrinsics.
    """
    root = spec.path
    _require_folder(root, "DAVIS root")
    pairs = list_davis_sequence(root, spec.sequence)
    if not pairs:
        raise InputDataError(f"DAVIS sequence '{spec.sequence}' under {root} has no frames; an empty sequence cannot be ingested")
    fps = spec.fps or DAVIS_DEFAULT_FPS
    camera = resolve_camera(spec.camera, root, spec.seq) if spec.camera is not None else None
    frames = [FrameRecord(i / fps, str(image), mask_file=mask) for i, (image, mask) in enumerate(pairs)]
    return SourceSequence(source="davis", path=root, camera=camera, frames=frames, has_masks=True)


def open_source(spec: SequenceSpec, max_dt: float) -> SourceSequence:
    """The reader for a catalog entry (``toy`` must already be generated: its ``path`` is set)."""
    if spec.source in ("tum", "bonn", "toy"):
        return open_tum_layout(spec, max_dt)
    if spec.source == "wildslam":
        # Mocap sequences come in the TUM layout; iPhone sequences are image folders without poses.
        return open_tum_layout(spec, max_dt) if (spec.path / "rgb.txt").is_file() else open_image_folder(spec)
    if spec.source == "images":
        return open_image_folder(spec)
    if spec.source == "video":
        return open_video(spec)
    if spec.source == "davis":
        return open_davis(spec)
    raise CatalogError(f"sequence '{spec.seq}': source '{spec.source}' has no reader")


def raw_files(spec: SequenceSpec) -> list[Path]:
    """The raw files whose content defines a sequence's frames (for the fingerprint).

    Listed from the folders without parsing anything, so it never fails on bad input (the
    ingest itself reports that).
    """
    path = spec.path
    if path is None or not path.exists():
        return []
    if path.is_file():
        files = [path, path.parent / CAMERA_FILE_NAME]
    elif spec.source == "davis":
        files = []
        for kind in ("JPEGImages", "Annotations"):
            folder = path / kind / DAVIS_QUALITY / (spec.sequence or "")
            files += sorted(folder.glob("*")) if folder.is_dir() else []
    else:
        files = [p for p in path.iterdir() if p.is_file()]
        for sub in ("rgb", "depth", MASKS_FOLDER):
            if (path / sub).is_dir():
                files += [p for p in (path / sub).iterdir() if p.is_file()]
    if spec.camera is not None and not is_camera_name(spec.camera):
        files.append(Path(spec.camera))
    return sorted({p for p in files if p.is_file()})
