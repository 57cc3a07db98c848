"""The Gaussian map's parameters and how Gaussians are added: insertion at newly observed static pixels and the
static KD-tree occlusion fill (GGD-SLAM's mapping), on tensors, no file I/O.

Conventions: means in the world frame of the trajectory (camera-to-world poses, :mod:`ggd_flow.geometry`),
scales are standard deviations stored as logs, quaternions (w, x, y, z) as gsplat and the 3DGS PLY, opacities
stored as logits, colours linear in [0, 1] (view-independent).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ggd_flow.geometry_torch import backproject, transform_points


@dataclass
class GaussianMap:
    """The optimised tensors of the map, all with the same N and dtype."""

    means: Tensor  # [N, 3] world frame
    log_scales: Tensor  # [N, 3] log standard deviations
    quats: Tensor  # [N, 4] (w, x, y, z), not necessarily normalised
    opacity_logits: Tensor  # [N]
    colors: Tensor  # [N, 3] in [0, 1]

    FIELDS = ("means", "log_scales", "quats", "opacity_logits", "colors")

    def __post_init__(self):
        count = self.means.shape[0]
        shapes = {"means": (count, 3), "log_scales": (count, 3), "quats": (count, 4), "opacity_logits": (count,), "colors": (count, 3)}
        for name, shape in shapes.items():
            tensor = getattr(self, name)
            assert tuple(tensor.shape) == shape, f"GaussianMap.{name} is {shape}, got {tuple(tensor.shape)}"
            assert tensor.dtype == self.means.dtype, f"GaussianMap.{name} has dtype {tensor.dtype}, means {self.means.dtype}"

    @classmethod
    def empty(cls, dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu") -> "GaussianMap":
        def zeros(*shape: int) -> Tensor:
            return torch.zeros(shape, dtype=dtype, device=device)

        return cls(zeros(0, 3), zeros(0, 3), zeros(0, 4), zeros(0), zeros(0, 3))

    def __len__(self) -> int:
        return int(self.means.shape[0])

    def tensors(self) -> list[Tensor]:
        return [getattr(self, name) for name in self.FIELDS]

    def scales(self) -> Tensor:  # [N, 3]
        return self.log_scales.exp()

    def opacities(self) -> Tensor:  # [N]
        return torch.sigmoid(self.opacity_logits)

    def ply_arrays(self) -> dict[str, Tensor]:
        """The arguments of :func:`ggd_flow.mapping.ply.write_gaussian_ply` (detached).

        The file stores opacity logits; a float32 sigmoid rounds to exactly 1 above a logit of about 17 (an
        opaque Gaussian), so logits are clipped to +-15 first (opacity within 3e-7 of 0 or 1, as rendered).
        """
        return {
            "means": self.means.detach(), "colors_rgb": self.colors.detach(), "scales": self.scales().detach(),
            "opacities": torch.sigmoid(self.opacity_logits.detach().clamp(-15.0, 15.0)), "quats": self.quats.detach(),
        }

    def concatenate(self, other: "GaussianMap") -> "GaussianMap":
        """This map followed by ``other`` (new leaf tensors, detached)."""
        return GaussianMap(*(torch.cat([a.detach(), b.detach()]) for a, b in zip(self.tensors(), other.tensors())))

    def select(self, keep: Tensor) -> "GaussianMap":  # keep: [N] bool
        """The Gaussians where ``keep`` is True (new leaf tensors, detached)."""
        return GaussianMap(*(tensor.detach()[keep] for tensor in self.tensors()))


def new_gaussians(
    points: Tensor,  # [M, 3] world frame
    colors: Tensor,  # [M, 3] in [0, 1]
    sigma: Tensor,  # [M] isotropic standard deviation
    opacity: float,
) -> GaussianMap:
    """Isotropic, axis-aligned Gaussians with one opacity."""
    count = points.shape[0]
    assert points.shape == (count, 3) and colors.shape == (count, 3) and sigma.shape == (count,), (
        f"points [M, 3], colors [M, 3], sigma [M]; got {tuple(points.shape)}, {tuple(colors.shape)}, {tuple(sigma.shape)}"
    )
    assert 0 < opacity < 1, f"opacity must be in (0, 1), got {opacity}"
    quats = torch.zeros((count, 4), dtype=points.dtype, device=points.device)
    quats[:, 0] = 1.0
    logit = torch.full((count,), float(np.log(opacity / (1 - opacity))), dtype=points.dtype, device=points.device)
    return GaussianMap(points, sigma.log()[:, None].expand(count, 3).clone(), quats, logit, colors.clamp(0, 1))


def stratified_pixels(
    candidates: Tensor,  # [H, W] bool: pixels that may be sampled
    stride: int,
    generator: torch.Generator,
) -> Tensor:  # [M, 2] long (row, col)
    """One pixel drawn uniformly among the candidates of every ``stride x stride`` block that has any.

    Stratified rather than plain random subsampling: the samples cover the image evenly (no clumps, no
    holes), at one per block, i.e. about 1/stride^2 of the candidates.
    """
    assert candidates.dtype == torch.bool and candidates.ndim == 2, f"candidates is [H, W] bool, got {candidates.dtype} {tuple(candidates.shape)}"
    height, width = candidates.shape
    rows, cols = -(-height // stride), -(-width // stride)
    padded = torch.zeros((rows * stride, cols * stride), dtype=torch.bool, device=candidates.device)
    padded[:height, :width] = candidates
    blocks = padded.reshape(rows, stride, cols, stride).permute(0, 2, 1, 3).reshape(rows * cols, stride * stride)
    # A random key per candidate; the block's largest key picks its sample (uniform among its candidates).
    keys = torch.rand(blocks.shape, generator=generator, device="cpu").to(candidates.device)
    keys = torch.where(blocks, keys + 1.0, torch.zeros_like(keys))
    best = keys.argmax(dim=1)
    has_candidate = blocks.any(dim=1)
    block_index = torch.nonzero(has_candidate)[:, 0]
    offset = best[has_candidate]
    row = (block_index // cols) * stride + offset // stride
    col = (block_index % cols) * stride + offset % stride
    return torch.stack([row, col], dim=1)


def footprint_sigma(
    depth: Tensor,  # [M] camera z of the samples
    focal: float,
    stride: int,
    scale_factor: float,
) -> Tensor:  # [M]
    """Initial standard deviation ``scale_factor * stride * z / f``: the samples' pixel spacing at their depth.

    The paper's fixed initial radius (0.1 scene units) does not follow the depth or the sampling density; this
    keeps the projected size the same (``scale_factor * stride`` pixels) at every depth.
    """
    return scale_factor * stride * depth / focal


def insertion_gaussians(
    rgb: Tensor,  # [H, W, 3] in [0, 1]
    depth: Tensor,  # [H, W] camera z (0 or non-finite: unknown)
    static: Tensor,  # [H, W] bool: pixels not under the dynamic mask
    newly_observed: Tensor,  # [H, W] bool: pixels the map does not explain yet (rendered alpha low)
    camera_to_world: Tensor,  # [4, 4]
    intrinsics: Tensor,  # [3, 3]
    *,
    stride: int,
    scale_factor: float,
    opacity: float,
    generator: torch.Generator,
) -> tuple[GaussianMap, Tensor]:  # map of M Gaussians, [M, 2] long (row, col) of their pixels
    """New Gaussians at newly observed static pixels with a known depth: one per ``stride`` block (see
    :func:`stratified_pixels`), at the pixel's back-projection, with its colour, the footprint scale and
    ``opacity``."""
    valid = torch.isfinite(depth) & (depth > 0)
    pixels = stratified_pixels(static & newly_observed & valid, stride, generator)
    return _gaussians_at(pixels, depth[pixels[:, 0], pixels[:, 1]], rgb[pixels[:, 0], pixels[:, 1]], camera_to_world, intrinsics,
                         stride, scale_factor, opacity), pixels


def _gaussians_at(
    pixels: Tensor,  # [M, 2] long (row, col)
    depth: Tensor,  # [M] camera z
    colors: Tensor,  # [M, 3]
    camera_to_world: Tensor,  # [4, 4]
    intrinsics: Tensor,  # [3, 3]
    stride: int,
    scale_factor: float,
    opacity: float,
) -> GaussianMap:
    uv = torch.stack([pixels[:, 1], pixels[:, 0]], dim=1).to(depth.dtype)
    points = transform_points(camera_to_world, backproject(uv, depth, intrinsics))
    sigma = footprint_sigma(depth, float(intrinsics[0, 0]), stride, scale_factor)
    return new_gaussians(points, colors, sigma, opacity)


def knn_fill_gaussians(
    rgb: Tensor,  # [H, W, 3] in [0, 1]
    depth: Tensor,  # [H, W] camera z (0 or non-finite: unknown)
    static: Tensor,  # [H, W] bool: pixels not under the dynamic mask
    newly_observed: Tensor,  # [H, W] bool
    camera_to_world: Tensor,  # [4, 4]
    intrinsics: Tensor,  # [3, 3]
    *,
    k: int,
    stride: int,
    scale_factor: float,
    fill_scale: float,
    opacity: float,
    generator: torch.Generator,
) -> GaussianMap:
    """Static KD-tree occlusion fill (GGD-SLAM): Gaussians for the newly observed pixels under the dynamic mask.

    A ``scipy.spatial.cKDTree`` holds the image positions of this frame's static samples with a known depth
    (one per ``stride`` block); each dynamic sample (also one per block) draws one of its ``k`` nearest static
    samples uniformly and takes its depth and colour, so the hole is covered by the surface around it, not
    by the mover. Fill Gaussians are ``fill_scale`` times larger than inserted ones and have opacity
    ``opacity``. Nothing to fill, or no static sample to draw from: an empty map.
    """
    from scipy.spatial import cKDTree

    valid = torch.isfinite(depth) & (depth > 0)
    holes = stratified_pixels(~static & newly_observed, stride, generator)
    sources = stratified_pixels(static & valid, stride, generator)
    if len(holes) == 0 or len(sources) == 0:
        return GaussianMap.empty(rgb.dtype, rgb.device)
    tree = cKDTree(sources.cpu().numpy().astype(np.float64))
    neighbours = min(k, len(sources))
    _, nearest = tree.query(holes.cpu().numpy().astype(np.float64), k=neighbours)  # [Q, k] indices into sources
    nearest = torch.as_tensor(np.asarray(nearest).reshape(len(holes), neighbours), device=rgb.device)
    pick = torch.randint(neighbours, (len(holes),), generator=generator).to(rgb.device)
    donors = sources[nearest[torch.arange(len(holes), device=rgb.device), pick]]  # [Q, 2]
    return _gaussians_at(holes, depth[donors[:, 0], donors[:, 1]], rgb[donors[:, 0], donors[:, 1]], camera_to_world, intrinsics,
                         stride, scale_factor * fill_scale, opacity)
