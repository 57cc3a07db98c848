"""Camera models of the raw sequences: published calibrations and ``camera.yaml`` files.

How a catalog's ``camera:`` is read (one rule, docs/ingest.md "Cameras"): ``auto`` or a known name
(:data:`KNOWN_CAMERAS`) is that camera; any other value is the path of a camera file, relative to the
folder of the catalog file that declares it (the catalog makes it absolute, as it does ``path:``).

A ``camera.yaml`` holds ``fx fy cx cy`` (pixels), optionally ``width``/``height`` (the image size
the calibration is for) and ``distortion`` (OpenCV order ``k1 k2 p1 p2 [k3 ...]``)::

    width: 640
    height: 480
    fx: 520.9
    fy: 521.0
    cx: 325.1
    cy: 249.7
    distortion: [0.2312, -0.7849, -0.0033, -0.0001, 0.9172]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.geometry import intrinsics_matrix

CAMERA_FILE_NAME = "camera.yaml"
_DISTORTION_LENGTHS = (4, 5, 8, 12, 14)  # the coefficient counts OpenCV accepts


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera with OpenCV's distortion model."""

    fx: float
    """Focal length along image columns, pixels."""
    fy: float
    """Focal length along image rows, pixels."""
    cx: float
    """Principal point column, pixels (centre of the top-left pixel is 0)."""
    cy: float
    """Principal point row, pixels."""
    distortion: tuple[float, ...] = ()
    """OpenCV coefficients ``k1 k2 p1 p2 [k3 ...]``; empty or all zero: images are undistorted."""
    width: int | None = None
    """Image width the calibration is for (None: taken from the first image)."""
    height: int | None = None
    """Image height the calibration is for (None: taken from the first image)."""
    name: str = "custom"
    """A known calibration's name, ``nominal``, or the file it was read from."""

    def intrinsics(self) -> np.ndarray:
        """K ``[3, 3]`` float64 for the calibration's own image size."""
        return intrinsics_matrix(self.fx, self.fy, self.cx, self.cy)

    @property
    def has_distortion(self) -> bool:
        return any(abs(c) > 0.0 for c in self.distortion)

    @property
    def size(self) -> tuple[int, int] | None:
        """``(height, width)`` or None when the calibration does not say."""
        return None if self.width is None or self.height is None else (self.height, self.width)

    def with_size(self, height: int, width: int) -> "CameraModel":
        if self.name == AUTO_CAMERA:
            return auto_camera(height, width)
        return replace(self, height=int(height), width=int(width))


# Published colour-camera calibrations of the TUM RGB-D benchmark (vision.in.tum.de, "File
# formats": "Intrinsic Camera Calibration of the Kinect"); freiburg3 images are already
# undistorted by the benchmark. Bonn RGB-D Dynamic: the calibration on the dataset's page
# (www.ipb.uni-bonn.de/data/rgbd-dynamic-dataset/).
KNOWN_CAMERAS: dict[str, CameraModel] = {
    "freiburg1": CameraModel(517.3, 516.5, 318.6, 255.3, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633), 640, 480, "freiburg1"),
    "freiburg2": CameraModel(520.9, 521.0, 325.1, 249.7, (0.2312, -0.7849, -0.0033, -0.0001, 0.9172), 640, 480, "freiburg2"),
    "freiburg3": CameraModel(535.4, 539.2, 320.1, 247.6, (), 640, 480, "freiburg3"),
    "bonn": CameraModel(542.822841, 542.576870, 315.593520, 237.756098, (0.039903, -0.099343, -0.000730, -0.000144, 0.0), 640, 480, "bonn"),
}


AUTO_CAMERA = "auto"
AUTO = CameraModel(math.nan, math.nan, math.nan, math.nan, name=AUTO_CAMERA)
"""``camera: auto``, footage without calibration. Its numbers depend on the image size, so
:meth:`CameraModel.with_size` (at the first frame) turns it into :func:`auto_camera`; until then they are NaN."""


def is_camera_name(value: str) -> bool:
    """Whether a ``camera:`` value names a camera (``auto`` or a known one) rather than a file."""
    return value == AUTO_CAMERA or value in KNOWN_CAMERAS


def parse_camera_config(values: object, where: str) -> CameraModel:
    """A camera from the mapping of a ``camera.yaml`` (``where`` names it in errors)."""
    if not isinstance(values, dict):
        raise InputDataError(f"{where}: expected a mapping with fx, fy, cx, cy (see docs/ingest.md), got {type(values).__name__}")
    unknown = sorted(set(values) - {"fx", "fy", "cx", "cy", "width", "height", "distortion"})
    if unknown:
        raise InputDataError(f"{where}: unknown key(s) {unknown}; allowed: fx, fy, cx, cy, width, height, distortion")
    missing = [key for key in ("fx", "fy", "cx", "cy") if key not in values]
    if missing:
        raise InputDataError(f"{where}: missing {missing}; a camera file needs fx, fy, cx, cy in pixels")
    try:
        focal_centre = [float(values[key]) for key in ("fx", "fy", "cx", "cy")]
        distortion = tuple(float(c) for c in (values.get("distortion") or ()))
        width = None if values.get("width") is None else int(values["width"])
        height = None if values.get("height") is None else int(values["height"])
    except (TypeError, ValueError) as exc:
        raise InputDataError(f"{where}: camera values must be numbers ({exc})") from None
    if focal_centre[0] <= 0 or focal_centre[1] <= 0:
        raise InputDataError(f"{where}: fx and fy must be positive, got {focal_centre[:2]}")
    if distortion and len(distortion) not in _DISTORTION_LENGTHS:
        raise InputDataError(
            f"{where}: distortion has {len(distortion)} coefficients; OpenCV takes {_DISTORTION_LENGTHS} (k1 k2 p1 p2 [k3 ...])"
        )
    if (width is None) != (height is None) or (width is not None and (width <= 0 or height <= 0)):
        raise InputDataError(f"{where}: give both width and height (positive), or neither")
    return CameraModel(*focal_centre, distortion, width, height, name=where)


def load_camera_file(path: Path) -> CameraModel:
    """Read a ``camera.yaml``."""
    import yaml

    try:
        values = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise InputDataError(f"camera file {path} does not exist; create it (see docs/ingest.md) or name a known camera") from None
    except yaml.YAMLError as exc:
        raise InputDataError(f"camera file {path} is not valid YAML ({exc}); fix it (see docs/ingest.md)") from None
    return parse_camera_config(values, str(path))


def resolve_camera(spec: str | None, sequence_dir: Path, seq: str, default: str | None = None) -> CameraModel | None:
    """The camera of a sequence.

    ``spec`` is ``auto`` (:data:`AUTO`), a known name (``freiburg1``...) or the path of a camera file
    (see the module docstring; the catalog has made it absolute). Without ``spec``,
    ``sequence_dir/camera.yaml`` is used when present, else the ``default`` known name; None when
    there is none of these (the caller decides).
    """
    if spec is None:
        candidate = sequence_dir / CAMERA_FILE_NAME
        if candidate.is_file():
            return load_camera_file(candidate)
        return KNOWN_CAMERAS[default] if default is not None else None
    if spec == AUTO_CAMERA:
        return AUTO
    if spec in KNOWN_CAMERAS:
        return KNOWN_CAMERAS[spec]
    problem = camera_file_problem(spec, seq)
    if problem:
        raise CatalogError(problem)
    return load_camera_file(Path(spec))


def camera_file_problem(spec: str, seq: str) -> str | None:
    """Why ``camera: spec`` (not a camera name) names no existing file; None when it does."""
    if Path(spec).is_file():
        return None
    return (f"sequence '{seq}': camera '{spec}' is neither a known camera ({', '.join(sorted(KNOWN_CAMERAS))}) nor an existing "
            "file; name one of the known cameras, give the path of a camera.yaml (relative to the catalog file), "
            "or write camera: auto for footage without calibration")


def auto_camera(height: int, width: int) -> CameraModel:
    """COLMAP's default pinhole for an image without calibration: focal length 1.2 x the long side
    (about 45 degrees of field of view across it), principal point at the image centre, no distortion."""
    focal = 1.2 * float(max(height, width))
    return CameraModel(focal, focal, (width - 1) / 2.0, (height - 1) / 2.0, (), width, height, AUTO_CAMERA)


def auto_camera_note(height: int, width: int) -> str:
    """The warning a sequence ingested with ``camera: auto`` gets: what was assumed."""
    return (f"no calibration (camera: auto): assumed COLMAP's default pinhole for its {width}x{height} images, focal "
            f"length 1.2 x {max(height, width)} = {auto_camera(height, width).fx:g} px, principal point at the image "
            "centre, no distortion; trajectories and maps are only as right as this guess (docs/ingest.md, 'camera: auto')")


def nominal_camera(height: int, width: int) -> CameraModel:
    """A stand-in pinhole for footage without calibration (DAVIS): focal length = the long side
    (about 53 degrees of horizontal field of view), principal point at the image centre."""
    focal = float(max(height, width))
    return CameraModel(focal, focal, (width - 1) / 2.0, (height - 1) / 2.0, (), width, height, "nominal")
