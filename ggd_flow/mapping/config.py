"""The map stage's settings (catalog block ``mapping:``), one typed dataclass; docs/mapping.md says why each
default is what it is."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from ggd_flow.config import config_from_dict
from ggd_flow.errors import CatalogError

MASK_SOURCES = ("gmm", "gt", "none")
DEPTH_SOURCES = ("tracked", "prior")


@dataclass(frozen=True)
class MappingConfig:
    """Incremental 3D Gaussian map over the tracked keyframes (GGD-SLAM's mapping, scheduled for a CPU)."""

    masks: str = "gmm"
    """Dynamic mask M of the mapping losses and the occlusion fill: gmm (masks stage) | gt | none (M = 0)."""
    depth: str = "tracked"
    """D_est of insertion and of L_3DGS's depth term: tracked (the track stage's keyframe depth, upsampled) |
    prior (the depth prior tracking was given, ``tracking.depth_prior``; refused when that is none)."""
    uncertainty: bool = True
    """Learn the uncertainty U (MLP on the patch features, GMM prior); false: U = 1 (the paper's ablation)."""
    adaptive_ssim: bool = True
    """SSIM windows count only static pixels (distractor-adaptive SSIM); false: plain SSIM (S = 1 in its windows)."""
    knn_fill: bool = True
    """Fill pixels under the dynamic mask from k static neighbours (static KD-tree); false: leave them empty."""
    init_opacity: float = 0.5
    """Opacity of a newly inserted Gaussian (the paper's 0.5)."""
    sample_stride: int = 4
    """Insertion samples one random pixel in every stride x stride block of the newly observed pixels."""
    scale_factor: float = 0.5
    """Initial standard deviation = scale_factor * sample_stride * depth / focal: half the spacing of the samples,
    so neighbours overlap at one sigma, whatever the depth."""
    new_alpha: float = 0.5
    """A pixel is newly observed when the map's rendered alpha there is below this."""
    knn_k: int = 10
    """Static neighbours (in the image) among which each fill Gaussian draws its depth and colour (the paper's 10)."""
    fill_scale: float = 1.5
    """Fill Gaussians are this much larger than inserted ones (they stand for a surface nobody saw)."""
    fill_opacity: float = 0.8
    """Opacity of a fill Gaussian (raised over init_opacity so the hole is covered at once)."""
    fill_placeholder: bool = False
    """Fill Gaussians stand in only until the real surface is seen: 'newly observed' counts the non-fill Gaussians
    alone, and fill Gaussians whose centre projects onto a pixel where real ones are inserted are removed."""
    t_max: float = 0.1
    """T_max of L_prior = sum M |1/U - T_max| (the paper's 0.1: U is pulled to 10 on moving pixels)."""
    lambda_d: float = 0.5
    """lambda_d: weight of the depth term in L_3DGS (the paper's 0.5)."""
    lambda_photometric: float = 1.0
    """lambda_1 of the mapping loss, on L_3DGS."""
    lambda_isotropic: float = 10.0
    """lambda_2 of the mapping loss, on L_iso (WildGS-SLAM's 10)."""
    lambda_ssim: float = 0.2
    """lambda_3 of the mapping loss, on L_ssim_dy (3DGS's 0.2 D-SSIM share)."""
    uncertainty_lambda_photometric: float = 1.0
    """lambda_1 of L_uncer, on L_3DGS (renders detached)."""
    uncertainty_lambda_prior: float = 1.0
    """lambda_2 of L_uncer, on L_prior."""
    uncertainty_lambda_log: float = 0.1
    """lambda_3 of L_uncer, on log U: a pixel's optimum is U^2 = 2 lambda_1 r / lambda_3, so U = 1 at residual 0.05."""
    uncertainty_hidden: int = 32
    """Hidden width of the uncertainty MLP (two layers)."""
    uncertainty_floor: float = 0.1
    """U = floor + softplus(MLP output): the largest weight 1/U^2 a pixel can get is 1/floor^2."""
    iterations_per_keyframe: int = 10
    """Optimisation steps after each new keyframe (WildGS-SLAM: 450, Splat-SLAM: 60 on a GPU)."""
    window: int = 8
    """Keyframes those steps draw views from: the newest every other step, else one of the window at random."""
    final_iterations: int = 100
    """Final refinement steps over all keyframes, drawn at random (WildGS-SLAM: 20,000; 3,000 fast)."""
    prune_opacity: float = 0.05
    """After each keyframe's steps, Gaussians whose opacity fell below this are removed."""
    lr_means: float = 0.001
    """Adam learning rate of the means, in units of the median keyframe depth."""
    lr_colors: float = 0.01
    """Adam learning rate of the colours (in [0, 1])."""
    lr_opacities: float = 0.05
    """Adam learning rate of the opacity logits."""
    lr_scales: float = 0.01
    """Adam learning rate of the log scales."""
    lr_quats: float = 0.002
    """Adam learning rate of the rotation quaternions."""
    lr_exposure: float = 0.01
    """Adam learning rate of each keyframe's exposure (a, b): rendered colour exp(a) I + b."""
    lr_uncertainty: float = 0.001
    """Adam learning rate of the uncertainty MLP."""
    seed: int = 0
    """Seed of the sampling, the view order and the MLP's initial weights."""
    device: str = "cpu"
    """cpu | cuda (on CUDA with gsplat installed, gsplat's rasteriser is used)."""
    threads: int = 0
    """torch threads (0: the worker's share of the cores, as the other stages; docs/mapping.md, "Threads")."""

    def __post_init__(self):
        for key, allowed in (("masks", MASK_SOURCES), ("depth", DEPTH_SOURCES), ("device", ("cpu", "cuda"))):
            if getattr(self, key) not in allowed:
                raise CatalogError(f"mapping.{key} is {getattr(self, key)!r}; use one of {list(allowed)}")
        for item in fields(self):
            value = getattr(self, item.name)
            if item.type == "bool" and not isinstance(value, bool):
                raise CatalogError(f"mapping.{item.name} is {value!r}; use true or false")
            if item.type == "int" and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
                raise CatalogError(f"mapping.{item.name} is {value!r}; it must be a whole number >= 0")
            if item.type == "float" and (isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0):
                raise CatalogError(f"mapping.{item.name} is {value!r}; it must be a finite number >= 0")
        for key in ("sample_stride", "window", "knn_k", "uncertainty_hidden"):
            if getattr(self, key) < 1:
                raise CatalogError(f"mapping.{key} is {getattr(self, key)}; it must be at least 1")
        for key in ("init_opacity", "fill_opacity"):
            if not 0 < getattr(self, key) < 1:
                raise CatalogError(f"mapping.{key} is {getattr(self, key)}; use a number in (0, 1), ends excluded")
        for key in ("new_alpha", "lambda_d", "prune_opacity"):
            if getattr(self, key) > 1:
                raise CatalogError(f"mapping.{key} is {getattr(self, key)}; use a number in [0, 1]")
        if self.uncertainty_floor <= 0 or self.scale_factor <= 0:
            raise CatalogError("mapping.uncertainty_floor and mapping.scale_factor must be > 0")

    @classmethod
    def from_params(cls, params: dict) -> "MappingConfig":
        """Build from the catalog's ``mapping:`` block; unknown keys are an error naming them."""
        return config_from_dict(cls, params, "params.mapping")
