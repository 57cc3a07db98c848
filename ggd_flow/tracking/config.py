"""The tracking stage's settings (catalog block ``tracking:``), one typed dataclass."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from ggd_flow.config import config_from_dict
from ggd_flow.errors import CatalogError

MASK_SOURCES = ("gmm", "gt", "none")
STATIC_WEIGHTS = ("mask", "prob")
DEPTH_PRIORS = ("none", "gt", "external", "network")
FLOW_PRESETS = ("ultrafast", "fast", "medium")


@dataclass(frozen=True)
class TrackingConfig:
    """Masked dense bundle adjustment (DROID-SLAM's structure, classical dense flow), see docs/tracking.md."""

    masks: str = "gmm"
    """Where the dynamic mask M comes from: gmm (the masks stage) | gt (the sequence's ground truth) | none."""
    static_weight: str = "mask"
    """How M becomes the static weight S: mask (S = 1 - M, the paper's hard mask) | prob (S = 1 - prob, soft;
    gmm only)."""
    static_floor: float = 0.0
    """Lowest static weight a pixel can get (0: masked pixels contribute nothing, as in the paper)."""
    depth_prior: str = "none"
    """Mono-depth prior D_est: none | gt (the sequence's depth, sensor or synthetic) | external (depth maps a user
    computed elsewhere, read from ``depth_prior_path``) | network (the depth stage's Depth Anything V2: a metric
    head is used as is, a relative one gets a scale and shift per keyframe fitted against the tracked inverse
    depth, docs/depth.md)."""
    depth_prior_path: str | None = None
    """For ``external``: a folder of per-frame depth PNGs (TUM scale 5000, named like ``frames.parquet``'s
    source files) or a zarr array ``[N, H, W]`` float metres at the frames' size."""
    lambda_depth: float = 1000.0
    """lambda_d: weight of the prior term sum S (d - 1/D_est)^2 on inverse depth (1/m)."""
    lambda_smooth: float = 0.01
    """lambda_s: weight of the smoothness term ||log(T_{k-1}^-1 T_k)||^2 between consecutive keyframes."""
    grid_stride: int = 8
    """Pixels between the solver's depth samples (DROID's 1/8 grid: 40x30 at 320x240)."""
    flow_preset: str = "medium"
    """OpenCV DIS preset of the correspondences (the flow stage's estimator)."""
    flow_finest_scale: int | None = 1
    """DIS finest pyramid level for the correspondences (null keeps the preset's)."""
    consistency_sigma: float = 0.3
    """Forward-backward consistency scale, pixels: confidence = 1 / (1 + (err / sigma)^2)."""
    huber: float = 1.5
    """Huber threshold of the reprojection residual, pixels."""
    motion_threshold: float = 5.0
    """New keyframe when the mean flow from the last keyframe exceeds this, pixels at the frames' size."""
    keyframe_every: int = 9
    """A keyframe is forced after this many frames (WildGS-SLAM's 9)."""
    warmup_keyframes: int = 5
    """Keyframes gathered before the first joint optimisation (DROID waits for 8)."""
    warmup_iterations: int = 15
    """Gauss-Newton iterations of that first optimisation."""
    window: int = 12
    """Keyframes in the frontend's sliding window (DROID: 25; 12 measured as accurate here, and cheaper)."""
    fixed_in_window: int = 2
    """Oldest keyframes of a full window whose poses stay fixed (they hold the gauge and the scale)."""
    temporal_radius: int = 3
    """Each keyframe is linked both ways to this many previous keyframes."""
    frontend_iterations: int = 3
    """Gauss-Newton iterations after each new keyframe."""
    backend_iterations: int = 12
    """Iterations of the final global optimisation over all keyframes."""
    proximity_edges: int = 3
    """Backend: extra edges per keyframe to older, non-adjacent keyframes that still overlap (0: none)."""
    proximity_max_flow: float = 40.0
    """Backend: a proximity edge needs a mean induced flow below this, pixels."""
    frontend_damping: float = 1e-4
    """lm of the frontend: the reduced system's diagonal grows by ep + lm * diag (DROID: 1e-4)."""
    frontend_epsilon: float = 0.1
    """ep of the frontend (DROID: 0.1)."""
    backend_damping: float = 1e-5
    """lm of the backend (DROID: 1e-5)."""
    backend_epsilon: float = 0.01
    """ep of the backend (DROID: 1e-2)."""
    min_depth: float = 0.25
    """Points nearer than this (normalised scale: mean inverse depth 1) are dropped (DROID: 0.25)."""
    refine_iterations: int = 5
    """Gauss-Newton iterations of the motion-only refinement of each non-keyframe."""
    device: str = "cpu"
    """cpu | cuda (the solver's tensors)."""
    threads: int = 0
    """torch threads for the solver (0: the worker's share of the cores; two measured 1.4x faster than one here,
    docs/tracking.md)."""

    def __post_init__(self):
        choices = {"masks": MASK_SOURCES, "static_weight": STATIC_WEIGHTS, "depth_prior": DEPTH_PRIORS, "flow_preset": FLOW_PRESETS}
        for key, allowed in choices.items():
            if getattr(self, key) not in allowed:
                raise CatalogError(f"tracking.{key} is {getattr(self, key)!r}; use one of {list(allowed)}")
        if self.static_weight == "prob" and self.masks != "gmm":
            raise CatalogError("tracking.static_weight: prob needs tracking.masks: gmm (only the motion model gives a probability)")
        if self.depth_prior == "external" and not self.depth_prior_path:
            raise CatalogError("tracking.depth_prior: external needs tracking.depth_prior_path (a folder of depth PNGs or a zarr array)")
        if self.device not in ("cpu", "cuda"):
            raise CatalogError(f"tracking.device is {self.device!r}; use cpu or cuda")
        integers = ("grid_stride", "keyframe_every", "window", "temporal_radius", "warmup_keyframes", "fixed_in_window")
        counts = ("warmup_iterations", "frontend_iterations", "backend_iterations", "proximity_edges", "refine_iterations", "threads")
        for key in integers + counts:
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < (0 if key in counts else 1):
                raise CatalogError(f"tracking.{key} is {value!r}; it must be a whole number >= {0 if key in counts else 1}")
        positive = ("huber", "consistency_sigma", "motion_threshold", "proximity_max_flow")
        non_negative = ("lambda_depth", "lambda_smooth", "static_floor", "min_depth", "frontend_damping", "frontend_epsilon",
                        "backend_damping", "backend_epsilon")
        for key in positive + non_negative:
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0 or (
                key in positive and value == 0
            ):
                raise CatalogError(f"tracking.{key} is {value!r}; it must be a finite number {'> 0' if key in positive else '>= 0'}")
        if self.static_floor > 1.0:
            raise CatalogError(f"tracking.static_floor is {self.static_floor!r}; use a number in [0, 1]")
        if self.flow_finest_scale is not None and (
            isinstance(self.flow_finest_scale, bool) or not isinstance(self.flow_finest_scale, int) or not 0 <= self.flow_finest_scale <= 4
        ):
            raise CatalogError(f"tracking.flow_finest_scale is {self.flow_finest_scale!r}; use null or a pyramid level 0..4")
        if self.fixed_in_window >= self.window:
            raise CatalogError(f"tracking.fixed_in_window is {self.fixed_in_window}; use 1 .. window - 1")
        if self.warmup_keyframes < 2:
            raise CatalogError(f"tracking.warmup_keyframes is {self.warmup_keyframes}; use at least 2")

    def external_depth_path(self, seq: str) -> Path | None:
        """``depth_prior_path`` for sequence ``seq`` (its ``{seq}`` replaced); None without an external prior."""
        if self.depth_prior != "external":
            return None
        return Path(str(self.depth_prior_path).replace("{seq}", seq))

    @classmethod
    def from_params(cls, params: dict) -> "TrackingConfig":
        """Build from the catalog's ``tracking:`` block; unknown keys are an error naming them."""
        return config_from_dict(cls, params, "params.tracking")
