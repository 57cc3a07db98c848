"""Geometric motion cue: dense optical flow t-1 -> t and the part of it ego-motion does not explain.

The pipeline per frame pair is

1. DIS optical flow (OpenCV) on grey images, from frame t-1 to frame t, in pixels;
2. a robust global motion model fitted (RANSAC) to a regular grid subsample of the flow's
   correspondences: a homography (exact for camera rotation or a planar scene), a fundamental
   matrix (any static rigid scene, movers that slide along epipolar lines excepted), or plane plus
   parallax (the homography, then the epipole its off-plane residuals point at);
3. the residual: for a homography, flow minus the homography-induced flow; for a fundamental
   matrix, the vector from the epipolar line of the pixel to where the flow takes it; for plane plus
   parallax, the homography residual less its component along the line through the epipole;
4. the cue: the residual in units of 1 % of the image diagonal, averaged over the feature patch grid.

Frame 0 has no previous frame: everything is zero there and ``valid`` is False.
All functions are pure (numpy / OpenCV in memory, no file I/O).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Iterator, NamedTuple

import cv2
import numpy as np

from ggd_flow.config import config_from_dict
from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.features.grid import feature_input_size, patch_grid_shape

DIS_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}
EGO_MOTION_MODELS = ("homography", "fundamental", "plane_parallax", "none")
CUE_UNIT_OF_DIAGONAL = 0.01
"""The cue is the residual divided by this fraction of the image diagonal (4 px at 240x320)."""
PARALLAX_MIN_SHARE = 0.05
"""Plane plus parallax: share of the sampled correspondences the homography must leave off the plane
(residual above the RANSAC threshold) before an epipole is sought; fewer is flow noise, not structure."""
PARALLAX_MIN_SUPPORT = 0.6
"""Plane plus parallax: share of those off-plane samples the epipole must explain to be used."""
EPIPOLE_MAX_DISTANCE = 1.0
"""Plane plus parallax: the epipole is used when it lies within this many image diagonals of the image
centre (the camera moves towards or away from the scene, so the parallax is radial). A farther epipole
is explained as well by a translating mover as by the scene (docs/motion_cue.md): the homography then."""
EPIPOLE_HYPOTHESES = 300
"""Two-sample epipole hypotheses RANSAC scores (each the meeting point of two residual lines)."""


@dataclass(frozen=True)
class FlowConfig:
    """How the flow and its ego-motion residual are computed (catalog block ``flow:``)."""

    dis_preset: str = "medium"
    """OpenCV DIS preset: ultrafast | fast | medium (speed/quality, see docs/motion_cue.md)."""
    dis_finest_scale: int | None = 0
    """Finest pyramid level DIS refines the flow on (0: full resolution); None keeps the preset's
    (medium: 1, i.e. half resolution, then upsampled)."""
    dis_patch_size: int | None = 6
    """Side of the patches DIS matches, pixels; None keeps the preset's (medium: 12)."""
    dis_patch_stride: int | None = 3
    """Stride between those patches, pixels; None keeps the preset's (medium: 8)."""
    ego_motion: str = "homography"
    """Global motion model removed from the flow: homography | fundamental | plane_parallax | none."""
    sample_step: int = 8
    """Stride in pixels of the grid of flow correspondences the model is fitted to."""
    ransac_threshold: float = 1.0
    """RANSAC inlier threshold in pixels (reprojection error, or distance to the epipolar line)."""
    seed: int = 0
    """Seed of OpenCV's RNG before each RANSAC fit (and of the epipole's), so results do not depend on earlier calls."""
    patch_size: int = 14
    """Patch size of the feature grid the cue is pooled to (``features.patch_size``)."""

    def __post_init__(self):
        if self.dis_preset not in DIS_PRESETS:
            raise CatalogError(f"flow.dis_preset is '{self.dis_preset}'; use one of {sorted(DIS_PRESETS)}")
        if self.ego_motion not in EGO_MOTION_MODELS:
            raise CatalogError(f"flow.ego_motion is '{self.ego_motion}'; use one of {list(EGO_MOTION_MODELS)}")
        if self.dis_finest_scale is not None and not 0 <= self.dis_finest_scale <= 4:
            raise CatalogError(f"flow.dis_finest_scale is {self.dis_finest_scale}; use null or a pyramid level 0..4")
        size, stride = self.dis_patch_size, self.dis_patch_stride
        # A null patch size means the preset's, so the stride is checked only against an explicit size.
        if (size is not None and size < 2) or (stride is not None and (stride < 1 or (size is not None and stride > size))):
            raise CatalogError(
                f"flow.dis_patch_size must be null or >= 2 and flow.dis_patch_stride null or 1..patch size "
                f"(got {size}, {stride})"
            )
        if self.sample_step < 1 or self.ransac_threshold <= 0 or self.patch_size < 1:
            raise CatalogError(
                "flow.sample_step and flow.patch_size must be >= 1 and flow.ransac_threshold > 0 "
                f"(got {self.sample_step}, {self.patch_size}, {self.ransac_threshold})"
            )

    @classmethod
    def from_params(cls, params: dict) -> "FlowConfig":
        """Build from the catalog's ``flow:`` block; unknown keys are an error naming them."""
        return config_from_dict(cls, params, "params.flow")


class EgoMotionFit(NamedTuple):
    """The global motion model fitted to one flow field."""

    model: str
    """homography | fundamental | plane_parallax | none (``none`` also when the fit failed; a plane_parallax
    config gives ``homography`` on frames where no epipole qualified)."""
    matrix: np.ndarray  # [3, 3] float64, maps frame t-1 pixels (homogeneous) to frame t
    inlier_fraction: float
    """Fraction of the sampled correspondences RANSAC kept (0 when the fit failed)."""
    epipole: np.ndarray | None = None  # [3] float64, homogeneous, frame t pixels (plane_parallax only)


class MotionFrame(NamedTuple):
    """The motion products of one frame t (from t-1 to t)."""

    flow: np.ndarray  # [H, W, 2] float32, pixels
    residual: np.ndarray  # [H, W, 2] float32, pixels
    cue: np.ndarray  # [H', W', 2] float32, units of CUE_UNIT_OF_DIAGONAL * diagonal
    valid: bool
    inlier_fraction: float
    ego_motion: str = "none"
    """The model the residual removed on this frame (``EgoMotionFit.model``; ``none`` on frame 0)."""


def to_gray(frame: np.ndarray) -> np.ndarray:
    """``frame: [H, W, 3] uint8 RGB`` -> ``[H, W] uint8`` grey."""
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8, (
        f"expected an [H, W, 3] uint8 RGB frame, got {frame.shape} {frame.dtype}"
    )
    return cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)


class FlowEstimator:
    """DIS optical flow with one preset; the OpenCV object is built once and reused.

    DIS keeps no state between calls (no initial flow is passed), so reuse is deterministic.
    """

    def __init__(
        self,
        preset: str = "medium",
        finest_scale: int | None = None,
        patch_size: int | None = None,
        patch_stride: int | None = None,
    ):
        """``preset`` sets every DIS parameter; the others, where not None, override the preset's."""
        if preset not in DIS_PRESETS:
            raise CatalogError(f"DIS preset '{preset}' is unknown; use one of {sorted(DIS_PRESETS)}")
        self.preset = preset
        self._dis = cv2.DISOpticalFlow_create(DIS_PRESETS[preset])
        if finest_scale is not None:
            self._dis.setFinestScale(finest_scale)
        if patch_size is not None:
            self._dis.setPatchSize(patch_size)
        if patch_stride is not None:
            self._dis.setPatchStride(patch_stride)

    @classmethod
    def from_config(cls, config: "FlowConfig") -> "FlowEstimator":
        return cls(config.dis_preset, config.dis_finest_scale, config.dis_patch_size, config.dis_patch_stride)

    def __call__(self, prev_gray: np.ndarray, gray: np.ndarray) -> np.ndarray:
        """``prev_gray, gray: [H, W] uint8`` -> flow ``[H, W, 2] float32`` (dx, dy) from prev to gray."""
        assert prev_gray.ndim == 2 and prev_gray.shape == gray.shape, (
            f"grey frames must be [H, W] of one size, got {prev_gray.shape} and {gray.shape}"
        )
        assert prev_gray.dtype == np.uint8 and gray.dtype == np.uint8, "grey frames must be uint8"
        return self._dis.calc(prev_gray, gray, None)


def pixel_grid(frame_hw: tuple[int, int], step: int = 1) -> np.ndarray:
    """Pixel centres ``[h, w, 2] float32`` (x, y) every ``step`` pixels, starting at ``step // 2``."""
    ys = np.arange(step // 2, frame_hw[0], step, dtype=np.float32)
    xs = np.arange(step // 2, frame_hw[1], step, dtype=np.float32)
    grid_x, grid_y = np.meshgrid(xs, ys)
    return np.stack([grid_x, grid_y], axis=-1)


def fit_ego_motion(flow: np.ndarray, config: FlowConfig) -> EgoMotionFit:
    """Fit ``config.ego_motion`` with RANSAC to flow correspondences sampled every ``sample_step`` px.

    ``flow: [H, W, 2] float32``. A failed fit (too few or degenerate correspondences) gives model
    ``none`` (identity), so the residual is then the flow itself.
    """
    assert flow.ndim == 3 and flow.shape[2] == 2, f"flow must be [H, W, 2], got {flow.shape}"
    identity = EgoMotionFit("none", np.eye(3), 0.0)
    if config.ego_motion == "none":
        return identity
    src = pixel_grid(flow.shape[:2], config.sample_step)
    dst = src + flow[src[..., 1].astype(int), src[..., 0].astype(int)]
    src, dst = src.reshape(-1, 2), dst.reshape(-1, 2)
    if len(src) < 8:
        return identity
    # OpenCV's RANSAC draws from the global RNG: seed it so a fit depends only on its input.
    cv2.setRNGSeed(config.seed)
    if config.ego_motion == "fundamental":
        matrix, inliers = cv2.findFundamentalMat(src, dst, cv2.FM_RANSAC, config.ransac_threshold, 0.999, 2000)
    else:
        matrix, inliers = cv2.findHomography(src, dst, cv2.RANSAC, config.ransac_threshold, maxIters=2000, confidence=0.999)
    if matrix is None or matrix.shape != (3, 3) or inliers is None:
        return identity
    if config.ego_motion == "fundamental":
        return EgoMotionFit("fundamental", matrix.astype(np.float64), float(np.mean(inliers)))
    homography = EgoMotionFit("homography", matrix.astype(np.float64), float(np.mean(inliers)))
    if config.ego_motion == "plane_parallax":
        epipole = fit_epipole(src.astype(np.float64), dst.astype(np.float64), homography.matrix, flow.shape[:2], config)
        if epipole is not None:
            return homography._replace(model="plane_parallax", epipole=epipole)
    return homography


def warp_points(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``points: [..., 2]`` pixels mapped by the homography ``matrix: [3, 3]`` -> ``[..., 2] float64``."""
    mapped = np.concatenate([points, np.ones(points.shape[:-1] + (1,))], axis=-1) @ matrix.T
    denominator = mapped[..., 2:3]
    return mapped[..., :2] / np.where(np.abs(denominator) < 1e-12, 1e-12, denominator)


def epipolar_directions(points: np.ndarray, epipole: np.ndarray) -> np.ndarray:
    """Unit directions ``[..., 2]`` of the lines joining ``points: [..., 2]`` (pixels) and the homogeneous
    ``epipole: [..., 3]`` (broadcast against the points; at infinity, ``epipole[2] == 0``, the lines are
    parallel to ``epipole[:2]``)."""
    direction = points * epipole[..., 2:] - epipole[..., :2]  # (point - epipole / w) * w: finite and infinite alike
    return direction / np.maximum(np.linalg.norm(direction, axis=-1, keepdims=True), 1e-12)


def across_epipolar_lines(residual: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """``residual, directions: [..., 2]`` -> the residual less its component along ``directions``."""
    along = np.sum(residual * directions, axis=-1, keepdims=True)
    return residual - along * directions


def fit_epipole(src: np.ndarray, dst: np.ndarray, homography: np.ndarray, frame_hw: tuple[int, int],
                config: FlowConfig) -> np.ndarray | None:
    """The epipole ``[3]`` (homogeneous, frame t pixels) the off-plane residuals point at, or None.

    ``src, dst: [n, 2]`` sampled correspondences, ``homography: [3, 3]`` the plane's. After the plane is
    removed, a static point's residual lies on the line through its warped position and the epipole
    (plane plus parallax). RANSAC over pairs of residual lines (their crossing is a hypothesis), an inlier
    being a residual whose component across the line to the hypothesis is under ``ransac_threshold``.
    None when too few samples are off the plane, too few of them agree, or the epipole is farther than
    ``EPIPOLE_MAX_DISTANCE`` diagonals from the image centre: there a translating mover's residuals fit
    a far epipole as well as the scene's parallax does.
    """
    assert src.ndim == 2 and src.shape[1] == 2 and dst.shape == src.shape, f"expected [n, 2] points, got {src.shape}, {dst.shape}"
    warped = warp_points(src, homography)
    residual = dst - warped
    off_plane = np.linalg.norm(residual, axis=1) > config.ransac_threshold
    if off_plane.sum() < max(8, PARALLAX_MIN_SHARE * len(src)):
        return None
    warped, residual = warped[off_plane], residual[off_plane]
    ones = np.ones((len(warped), 1))
    lines = np.cross(np.concatenate([warped, ones], 1), np.concatenate([warped + residual, ones], 1))  # [m, 3]
    rng = np.random.default_rng(config.seed)
    first, second = rng.integers(0, len(lines), (2, EPIPOLE_HYPOTHESES))
    hypotheses = np.cross(lines[first], lines[second])
    norms = np.linalg.norm(hypotheses, axis=1)
    hypotheses = hypotheses[norms > 1e-9] / norms[norms > 1e-9, None]  # parallel lines of one point: no crossing
    if len(hypotheses) == 0:
        return None
    directions = epipolar_directions(warped[None], hypotheses[:, None])  # [k, m, 2]
    across = np.linalg.norm(across_epipolar_lines(residual[None], directions), axis=-1)  # [k, m]
    inliers = across < config.ransac_threshold
    best = int(np.argmax(inliers.sum(axis=1)))
    if inliers[best].mean() < PARALLAX_MIN_SUPPORT:
        return None
    epipole = hypotheses[best]
    centre = np.array([frame_hw[1] / 2, frame_hw[0] / 2])
    if abs(epipole[2]) < 1e-12 or (np.linalg.norm(epipole[:2] / epipole[2] - centre)
                                    > EPIPOLE_MAX_DISTANCE * np.hypot(*frame_hw)):
        return None
    return epipole * np.sign(epipole[2])


def residual_flow(flow: np.ndarray, fit: EgoMotionFit) -> np.ndarray:
    """The flow ``[H, W, 2] float32`` minus what ``fit`` explains, ``[H, W, 2] float32`` pixels.

    Homography/none: ``flow(p) - (H p - p)``. Fundamental: the vector from the epipolar line
    ``F p`` to ``p + flow(p)`` (its component along the line is parallax-ambiguous, so dropped).
    Plane plus parallax: the homography residual less its component along the line from ``H p`` to
    the epipole (the parallax of a static point off the plane lies along it).
    """
    assert flow.ndim == 3 and flow.shape[2] == 2, f"flow must be [H, W, 2], got {flow.shape}"
    pixels = pixel_grid(flow.shape[:2]).astype(np.float64)
    if fit.model == "fundamental":
        homogeneous = np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], axis=-1)  # [H, W, 3]
        mapped = homogeneous @ fit.matrix.T
        target = pixels + flow
        normal = mapped[..., :2]  # epipolar line a x + b y + c = 0 in frame t: normal (a, b)
        norm_sq = np.maximum(np.sum(normal**2, axis=-1), 1e-12)
        signed = (np.sum(normal * target, axis=-1) + mapped[..., 2]) / norm_sq
        return (signed[..., None] * normal).astype(np.float32)
    warped = warp_points(pixels, fit.matrix)
    residual = flow - (warped - pixels)
    if fit.model == "plane_parallax":
        residual = across_epipolar_lines(residual, epipolar_directions(warped, fit.epipole))
    return residual.astype(np.float32)


def ego_motion_residual(flow: np.ndarray, config: FlowConfig) -> tuple[np.ndarray, EgoMotionFit]:
    """``flow: [H, W, 2] float32`` -> (residual ``[H, W, 2] float32`` pixels, the fit)."""
    fit = fit_ego_motion(flow, config)
    return residual_flow(flow, fit), fit


def cue_scale(frame_hw: tuple[int, int]) -> float:
    """Pixels per cue unit: ``CUE_UNIT_OF_DIAGONAL`` times the image diagonal."""
    return CUE_UNIT_OF_DIAGONAL * float(np.hypot(frame_hw[0], frame_hw[1]))


def _resize_to_feature_input(x: np.ndarray, patch_size: int) -> np.ndarray:
    """``x: [H, W, C]`` -> ``[H_in, W_in, C] float32`` (bilinear; values are not rescaled)."""
    assert x.ndim == 3, f"expected an [H, W, C] map, got shape {x.shape}"
    in_h, in_w = feature_input_size(x.shape[:2], patch_size)
    x = x.astype(np.float32, copy=False)
    if (in_h, in_w) == x.shape[:2]:
        return x
    resized = cv2.resize(x, (in_w, in_h), interpolation=cv2.INTER_LINEAR)
    return resized.reshape(in_h, in_w, x.shape[2])  # cv2 drops a single channel axis


def pool_to_grid(x: np.ndarray, patch_size: int = 14) -> np.ndarray:
    """Average ``x: [H, W, C]`` over the feature patch grid -> ``[H', W', C] float32``.

    Same grid as the features: resize to ``feature_input_size`` then one mean per ``p x p`` patch.
    """
    resized = _resize_to_feature_input(x, patch_size)
    grid_h, grid_w = patch_grid_shape(x.shape[:2], patch_size)
    patches = resized.reshape(grid_h, patch_size, grid_w, patch_size, x.shape[2])
    return patches.mean(axis=(1, 3), dtype=np.float64).astype(np.float32)


def pool_to_grid_reference(x: np.ndarray, patch_size: int = 14) -> np.ndarray:
    """Plain per-patch loop version of :func:`pool_to_grid` (the test oracle)."""
    resized = _resize_to_feature_input(x, patch_size)
    grid_h, grid_w = patch_grid_shape(x.shape[:2], patch_size)
    out = np.zeros((grid_h, grid_w, x.shape[2]), np.float32)
    for row in range(grid_h):
        for col in range(grid_w):
            patch = resized[row * patch_size : (row + 1) * patch_size, col * patch_size : (col + 1) * patch_size]
            out[row, col] = patch.reshape(-1, x.shape[2]).astype(np.float64).mean(axis=0)
    return out


def motion_cue(residual: np.ndarray, patch_size: int = 14) -> np.ndarray:
    """``residual: [H, W, 2]`` pixels -> cue ``[H', W', 2] float32`` in units of 1 % of the diagonal."""
    assert residual.ndim == 3 and residual.shape[2] == 2, f"residual must be [H, W, 2], got {residual.shape}"
    return pool_to_grid(residual / cue_scale(residual.shape[:2]), patch_size)


def motion_frames(frames: Iterable[np.ndarray], config: FlowConfig = FlowConfig()) -> Iterator[MotionFrame]:
    """Stream the motion products of a sequence; ``frames`` yields ``[H, W, 3] uint8`` RGB.

    Only frames t-1 and t are held. Frame 0 yields zeros with ``valid=False``.
    """
    estimator = FlowEstimator.from_config(config)
    prev_gray = None
    for index, frame in enumerate(frames):
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise InputDataError(f"frame {index} is {frame.shape} {frame.dtype}; expected [H, W, 3] uint8 RGB", frame=index)
        gray = to_gray(frame)
        if prev_gray is None:
            zeros = np.zeros(frame.shape[:2] + (2,), np.float32)
            grid_h, grid_w = patch_grid_shape(frame.shape[:2], config.patch_size)
            yield MotionFrame(zeros, zeros, np.zeros((grid_h, grid_w, 2), np.float32), False, 0.0)
        else:
            if gray.shape != prev_gray.shape:
                raise InputDataError(
                    f"frame {index} is {gray.shape[0]}x{gray.shape[1]} but frame {index - 1} is "
                    f"{prev_gray.shape[0]}x{prev_gray.shape[1]}; all frames of a sequence must share one size",
                    frame=index,
                )
            flow = estimator(prev_gray, gray)
            residual, fit = ego_motion_residual(flow, config)
            yield MotionFrame(flow, residual, motion_cue(residual, config.patch_size), True, fit.inlier_fraction, fit.model)
        prev_gray = gray
