"""Differentiable Gaussian rasteriser in plain PyTorch (colour, depth, alpha), gsplat 1.5.3's forward rules.

Compositing rules (gsplat's ``rasterize_to_pixels`` kernel), per pixel, over the Gaussians that
survive :func:`ggd_flow.mapping.projection.project_gaussians`, sorted front to back by camera z:

* ``d = mean2d - pixel``, ``sigma = 1/2 d^T Sigma_2D^-1 d``; ``alpha = min(0.999, o exp(-sigma))``;
  skip the Gaussian if ``sigma < 0`` or ``alpha < 1/255``.
* ``next_T = T (1 - alpha)``; if ``next_T <= 1e-4`` the pixel is done and this Gaussian is *not*
  composited; else ``C += alpha T c``, ``D += alpha T z``, ``T = next_T``.
* Outputs ``rgb = C + T bg``, ``alpha = 1 - T``, and depth in gsplat's ``"D"`` convention (accumulated
  ``sum_i w_i z_i``, background depth 0) by default, or ``"ED"`` (``D / max(alpha, 1e-10)``, the
  expected z); ``z`` is camera-frame depth as in :mod:`ggd_flow.geometry`.

Pixel ``(row i, column j)`` is sampled at ``(j, i)`` in the project's frame (centres at integers),
which is gsplat's ``(j + 0.5, i + 0.5)`` for ``K`` with ``cx + 0.5, cy + 0.5``: see
:mod:`ggd_flow.mapping.projection`.

Two compositors share the rules: :func:`composite_reference` loops over the Gaussians one by one
(vectorised over pixels, no tiles, no radius culling), written to be read against the rules; and
:func:`composite_tiled`, the fast one (docs/mapping.md, "Rasteriser"), that tests compare with it.
:func:`render` uses gsplat's CUDA ``rasterization`` instead when the tensors are on CUDA and gsplat is
installed.
"""

from __future__ import annotations

import functools
import math
from typing import Literal, NamedTuple

import torch
from torch import Tensor

from ggd_flow.mapping.projection import (
    ALPHA_THRESHOLD,
    EPS2D,
    FAR_PLANE,
    NEAR_PLANE,
    Projection,
    _check,
    check_image_size,
    covariances,
    gsplat_intrinsics,
    project_gaussians,
    world_to_camera_matrix,
)

MAX_ALPHA = 0.999
TRANSMITTANCE_FLOOR = 1e-4
"""Compositing stops before the transmittance would fall to this (``next_T <= 1e-4``: not composited)."""
TILE_SIZE = 8
CHUNK = 16
BLOCK_ELEMENTS = 1 << 17
DepthMode = Literal["D", "ED"]
_LOG_ALPHA_FLOOR = math.log(ALPHA_THRESHOLD) - 1.0
_LOG_MAX_ALPHA = math.log(MAX_ALPHA)


class Render(NamedTuple):
    """A rendered view; unpacks as ``rgb, depth, alpha``."""

    rgb: Tensor  # [H, W, 3] colour composited over the background
    depth: Tensor  # [H, W] camera z: "D" accumulated sum_i w_i z_i, or "ED" expected z (see depth_mode)
    alpha: Tensor  # [H, W] accumulated opacity 1 - T


def _check_scene(
    means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, colors: Tensor, background: Tensor | None
) -> None:
    _check("means", means, (None, 3))
    n, dtype = means.shape[0], means.dtype
    _check("opacities", opacities, (n,), dtype)
    _check("colors", colors, (n, 3), dtype)
    if background is not None:
        _check("background", background, (3,), dtype)


def _check_projected(
    projection: Projection, opacities: Tensor, colors: Tensor, background: Tensor | None, width: int, height: int
) -> int:
    means2d, depths, conics, radii = projection
    _check("means2d", means2d, (None, 2))
    n, dtype = means2d.shape[0], means2d.dtype
    _check("depths", depths, (n,), dtype)
    _check("conics", conics, (n, 3), dtype)
    assert isinstance(radii, Tensor) and radii.shape == (n, 2) and not radii.is_floating_point(), (
        f"radii must be an integer tensor of shape ({n}, 2), got {getattr(radii, 'shape', type(radii))}"
    )
    _check("opacities", opacities, (n,), dtype)
    _check("colors", colors, (n, 3), dtype)
    if background is not None:
        _check("background", background, (3,), dtype)
    check_image_size(width, height)
    return n


def _finish(
    accumulated: Tensor,  # [H, W, 5] sum of w * (r, g, b, z, 1)
    background: Tensor | None,  # [3]
    depth_mode: DepthMode,
) -> Render:
    rgb, depth, alpha = accumulated[..., :3], accumulated[..., 3], accumulated[..., 4]
    if background is not None:
        rgb = rgb + (1 - alpha)[..., None] * background
    return Render(rgb, _depth(depth, alpha, depth_mode), alpha)


def _depth(depth: Tensor, alpha: Tensor, depth_mode: DepthMode) -> Tensor:
    assert depth_mode in ("D", "ED"), f"depth_mode is 'D' (accumulated) or 'ED' (expected), got {depth_mode!r}"
    return depth if depth_mode == "D" else depth / alpha.clamp(min=1e-10)


def composite_reference(
    projection: Projection,  # means2d [N, 2], depths [N], conics [N, 3], radii [N, 2]
    opacities: Tensor,  # [N] in [0, 1]
    colors: Tensor,  # [N, 3]
    width: int,
    height: int,
    background: Tensor | None = None,  # [3]; None = black
    *,
    include: Tensor | None = None,  # [N] bool: Gaussians to composite; None = radii > 0
    depth_mode: DepthMode = "D",
) -> Render:
    """Front-to-back compositing written straight from the rules: a Python loop over the Gaussians in
    depth order, each step the body of gsplat's per-pixel kernel (applied to all pixels at once, each
    with its own transmittance and done flag). Slow: for tests on small scenes.
    """
    n = _check_projected(projection, opacities, colors, background, width, height)
    means2d, depths, conics, radii = projection
    dtype, device = means2d.dtype, means2d.device
    if include is None:
        include = (radii > 0).all(-1)
    assert include.shape == (n,) and include.dtype == torch.bool, f"include must be bool [{n}], got {include.shape}"
    order = torch.nonzero(include).flatten()
    order = order[torch.argsort(depths[order].detach(), stable=True)]
    rows, cols = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device), torch.arange(width, dtype=dtype, device=device), indexing="ij"
    )
    transmittance = torch.ones(height, width, dtype=dtype, device=device)
    done = torch.zeros(height, width, dtype=torch.bool, device=device)
    accumulated = torch.zeros(height, width, 5, dtype=dtype, device=device)
    features = torch.cat([colors, depths[:, None], torch.ones_like(depths)[:, None]], dim=-1)  # [N, 5]
    for g in order.tolist():
        dx, dy = means2d[g, 0] - cols, means2d[g, 1] - rows
        a, b, c = conics[g]
        sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
        alpha = torch.clamp(opacities[g] * torch.exp(-sigma), max=MAX_ALPHA)
        skip = (sigma < 0) | (alpha < ALPHA_THRESHOLD) | done
        next_t = transmittance * (1 - alpha)
        finished = ~skip & (next_t <= TRANSMITTANCE_FLOOR)
        done = done | finished
        used = ~skip & ~finished
        weight = torch.where(used, alpha * transmittance, torch.zeros_like(alpha))
        accumulated = accumulated + weight[..., None] * features[g]
        transmittance = torch.where(used, next_t, transmittance)
    rgb = accumulated[..., :3]
    if background is not None:
        rgb = rgb + transmittance[..., None] * background
    alpha_image = 1 - transmittance
    return Render(rgb, _depth(accumulated[..., 3], alpha_image, depth_mode), alpha_image)


class _Layout(NamedTuple):
    """Which Gaussian sits in which slot of which chunk (integer bookkeeping, no gradient)."""

    slot_gaussian: Tensor  # [C, B] index into the visible Gaussians; V marks an empty slot
    chunk_tile: Tensor  # [C] tile of each chunk (row-major over the tile grid)
    chunk_first: Tensor  # [C] index of the first chunk of the same tile
    chunk_last: Tensor  # [C] index of the last chunk of the same tile
    blocks: list[tuple[int, int]]  # chunk ranges [c0, c1) made of whole tiles, processed one at a time
    intersections: int  # (Gaussian, tile) pairs kept


def _tile_sigma_floor(
    a: Tensor,  # [M] conic (a, b, c)
    b: Tensor,  # [M]
    c: Tensor,  # [M]
    x_lo: Tensor,  # [M] offsets from the mean to the tile's first and last pixel centre columns
    x_hi: Tensor,  # [M]
    y_lo: Tensor,  # [M] and rows
    y_hi: Tensor,  # [M]
) -> Tensor:  # [M] min of sigma over the rectangle spanned by the tile's pixel centres
    """The quadratic form's minimum over a rectangle: 0 if the mean is inside, else its minimum over
    the four edges (each a clamped 1D quadratic). A lower bound of sigma at every pixel of the tile."""
    best = torch.full_like(a, math.inf)
    for dx in (x_lo, x_hi):  # vertical edges: dx fixed, dy in [y_lo, y_hi]
        dy = torch.minimum(torch.maximum(-b * dx / c, y_lo), y_hi)
        best = torch.minimum(best, 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy)
    for dy in (y_lo, y_hi):  # horizontal edges
        dx = torch.minimum(torch.maximum(-b * dy / a, x_lo), x_hi)
        best = torch.minimum(best, 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy)
    inside = (x_lo <= 0) & (x_hi >= 0) & (y_lo <= 0) & (y_hi >= 0)
    return best.masked_fill_(inside, 0.0)


@torch.no_grad()
def _layout(
    means2d: Tensor,  # [V, 2] project frame
    conics: Tensor,  # [V, 3]
    radii: Tensor,  # [V, 2]
    depths: Tensor,  # [V]
    opacities: Tensor,  # [V]
    width: int,
    height: int,
    tile_size: int,
    chunk: int,
    block_elements: int,
) -> _Layout:
    """Intersect the Gaussians' boxes with the tile grid (gsplat's ``isect_tiles`` rule, in its frame),
    drop the pairs where no pixel of the tile can reach alpha >= 1/255 (minimum of sigma over the tile
    above ln(255 o)), sort each tile's list front to back, cut it into chunks of ``chunk`` slots (only a
    tile's last chunk is padded) and group whole tiles into blocks of about ``block_elements`` slot-pixels."""
    device, dtype = means2d.device, means2d.dtype
    v = means2d.shape[0]
    tiles_x, tiles_y = -(-width // tile_size), -(-height // tile_size)
    by_depth = torch.argsort(depths, stable=True)  # work in depth order: a stable sort by tile keeps it
    per_gaussian = torch.index_select(
        torch.cat([means2d, conics, torch.log(opacities.clamp(min=ALPHA_THRESHOLD) / ALPHA_THRESHOLD)[:, None]], 1),
        0, by_depth,
    )  # [V, 6] mean (u, v), conic (a, b, c), ln(255 o)
    r = torch.index_select(radii, 0, by_depth).to(dtype)
    cx, cy = per_gaussian[:, 0] + 0.5, per_gaussian[:, 1] + 0.5  # gsplat's frame for the box
    x0 = torch.floor((cx - r[:, 0]) / tile_size).clamp_(0, tiles_x).long()
    x1 = torch.ceil((cx + r[:, 0]) / tile_size).clamp_(0, tiles_x).long()
    y0 = torch.floor((cy - r[:, 1]) / tile_size).clamp_(0, tiles_y).long()
    y1 = torch.ceil((cy + r[:, 1]) / tile_size).clamp_(0, tiles_y).long()
    nx = (x1 - x0).clamp_(min=0)
    counts = nx * (y1 - y0).clamp_(min=0)
    rank = torch.repeat_interleave(torch.arange(v, device=device), counts)  # depth rank of each (Gaussian, tile)
    local = torch.arange(rank.shape[0], device=device) - torch.index_select(torch.cumsum(counts, 0) - counts, 0, rank)
    width_g = torch.index_select(nx, 0, rank)
    row = torch.div(local, width_g, rounding_mode="floor")
    tx = torch.index_select(x0, 0, rank) + (local - row * width_g)
    ty = torch.index_select(y0, 0, rank) + row
    u, vv, a, b, c, reach = torch.index_select(per_gaussian, 0, rank).unbind(-1)
    x_lo = (tx * tile_size).to(dtype) - u
    y_lo = (ty * tile_size).to(dtype) - vv
    x_hi = torch.minimum(x_lo + (tile_size - 1), (width - 1) - u)
    y_hi = torch.minimum(y_lo + (tile_size - 1), (height - 1) - vv)
    floor = _tile_sigma_floor(a, b, c, x_lo, x_hi, y_lo, y_hi)
    kept = torch.nonzero(floor <= reach + 1e-3).flatten()  # 1e-3 of slack against rounding
    tile = torch.index_select(ty * tiles_x + tx, 0, kept)
    tile, order = torch.sort(tile, stable=True)
    gaussian = torch.index_select(by_depth, 0, torch.index_select(rank, 0, kept)[order])
    m = gaussian.shape[0]
    n_tiles = tiles_x * tiles_y
    per_tile = torch.bincount(tile, minlength=n_tiles)
    chunks_per_tile = (per_tile + chunk - 1) // chunk
    chunk_start = torch.cumsum(chunks_per_tile, 0) - chunks_per_tile
    position = torch.arange(m, device=device) - torch.index_select(torch.cumsum(per_tile, 0) - per_tile, 0, tile)
    n_chunks = int(chunks_per_tile.sum())
    slot_gaussian = torch.full((n_chunks * chunk,), v, dtype=torch.long, device=device)
    slot_gaussian[torch.index_select(chunk_start, 0, tile) * chunk + position] = gaussian
    chunk_tile = torch.repeat_interleave(torch.arange(n_tiles, device=device), chunks_per_tile)
    first = torch.index_select(chunk_start, 0, chunk_tile)
    last = first + torch.index_select(chunks_per_tile, 0, chunk_tile) - 1
    # Blocks: cut at the tile starts nearest above multiples of the target size.
    per_block = max(1, block_elements // (chunk * tile_size * tile_size))
    starts = chunk_start[chunks_per_tile > 0]
    targets = torch.tensor(list(range(per_block, n_chunks, per_block)), dtype=torch.long, device=device)
    cuts = starts[torch.searchsorted(starts, targets).clamp(max=max(len(starts) - 1, 0))] if len(targets) else targets
    bounds = sorted(set(cuts.tolist()) | {0, n_chunks})
    blocks = list(zip(bounds[:-1], bounds[1:]))
    return _Layout(slot_gaussian.view(n_chunks, chunk), chunk_tile, first, last, blocks, m)


def _in_tile_sums(
    values: Tensor,  # [c, P] one value per chunk and pixel (a block of whole tiles)
    first: Tensor,  # [c] first chunk of each chunk's tile, relative to the block
    last: Tensor | None,  # [c] last chunk of each chunk's tile, relative to the block (for later=True)
    later: bool,
) -> Tensor:  # [c, P] float64
    """Sum of ``values`` over the tile's chunks before each chunk (``later``: after it), from one
    float64 running sum over the block."""
    x = values.double()
    running = torch.cumsum(x, 0)  # inclusive
    if later:
        return running[last] - running
    return running - x - (running[first] - x[first])


class _ChunkState(NamedTuple):
    alpha: Tensor  # [c, B, P]
    one_minus: Tensor  # [c, B, P] 1 - alpha
    transmittance: Tensor  # [c, B, P] T before each Gaussian, 0 where left out
    weight: Tensor  # [c, B, P] alpha T


def _chunk_state(
    log_alpha_coefficients: Tensor,  # [c, B, 6]
    monomials: Tensor,  # [6, P]
    lower: Tensor,  # [B, B] lower triangle of ones
    first: Tensor,  # [c] relative to the block
) -> _ChunkState:
    """The forward rules on one block of whole tiles; every step in place where it can be (the block is
    sized to stay in the CPU's cache)."""
    # alpha = exp(min(ln o - sigma, ln 0.999)); the argument is also floored just below ln(1/255): exp is
    # slow far into its underflow range on the CPU, and anything floored there is skipped below anyway.
    alpha = (log_alpha_coefficients @ monomials).clamp_(min=_LOG_ALPHA_FLOOR, max=_LOG_MAX_ALPHA).exp_()
    torch.nn.functional.threshold_(alpha, _alpha_floor(alpha.dtype), 0.0)  # alpha < 1/255: skipped
    # ln(1 - alpha), rounding 1 - alpha as gsplat's T * (1 - alpha) does (log1p is also 4x slower here).
    one_minus = torch.rsub(alpha, 1.0)
    log_keep = torch.log(one_minus)
    log_after = lower @ log_keep  # inclusive prefix sums within the chunk
    log_after += _in_tile_sums(log_after[:, -1, :], first, None, later=False).to(alpha.dtype)[:, None, :]
    # next_T <= 1e-4: the pixel is done, this Gaussian and all after it are left out. Their ln T is set
    # to -30 (not -inf, which exp handles slowly): T before them is then below 1e-10, while a kept
    # Gaussian has T > 1e-4, so the second threshold zeroes exactly the left-out ones.
    torch.nn.functional.threshold_(log_after, math.log(TRANSMITTANCE_FLOOR), -30.0)
    transmittance = log_after.sub_(log_keep).exp_()
    torch.nn.functional.threshold_(transmittance, 1e-6, 0.0)
    return _ChunkState(alpha, one_minus, transmittance, alpha * transmittance)


def _log_alpha_coefficients(
    per_slot: Tensor,  # [C, B, 6] conic (a, b, c), mean (u, v), ln o
    tile_centres: Tensor,  # [C, 2]
) -> tuple[Tensor, Tensor, Tensor]:  # coefficients [C, B, 6], ex [C, B], ey [C, B]
    """``ln o - sigma`` at pixel offsets ``(du, dv)`` from the tile centre as coefficients of the monomials
    ``(du^2, dv^2, du dv, du, dv, 1)``. With ``e`` the mean relative to the tile centre, ``d = e - (du, dv)``:
    ``sigma = 1/2 a du^2 + 1/2 c dv^2 + b du dv - (a ex + b ey) du - (c ey + b ex) dv + sigma(0, 0)``."""
    a, b, c, mx, my, log_o = per_slot.unbind(-1)
    ex, ey = mx - tile_centres[:, :1], my - tile_centres[:, 1:]
    coefficients = torch.stack(
        [-0.5 * a, -0.5 * c, -b, a * ex + b * ey, c * ey + b * ex, log_o - (0.5 * (a * ex * ex + c * ey * ey) + b * ex * ey)],
        dim=-1,
    )
    return coefficients, ex, ey


def _log_alpha_coefficients_vjp(
    grad: Tensor,  # [C, B, 6] dL / d coefficients
    per_slot: Tensor,  # [C, B, 6]
    ex: Tensor,  # [C, B]
    ey: Tensor,  # [C, B]
) -> Tensor:  # [C, B, 6] dL / d per_slot
    """The chain rule through :func:`_log_alpha_coefficients` (by hand, on [C, B] tensors)."""
    g0, g1, g2, g3, g4, g5 = grad.unbind(-1)
    a, b, c = per_slot[..., 0], per_slot[..., 1], per_slot[..., 2]
    g3e, g4e = g3 - g5 * ex, g4 - g5 * ey  # the linear coefficients' gradients with the constant's share
    grad_a = ex * (g3 - 0.5 * g5 * ex) - 0.5 * g0
    grad_c = ey * (g4 - 0.5 * g5 * ey) - 0.5 * g1
    grad_b = ey * g3 + ex * g4e - g2
    grad_u = a * g3e + b * g4e
    grad_v = b * g3e + c * g4e
    return torch.stack([grad_a, grad_b, grad_c, grad_u, grad_v, g5], dim=-1)


class _Composite(torch.autograd.Function):
    """Front-to-back compositing of chunked slots, block by block, with a hand-written backward pass
    that recomputes each block's state instead of storing it.

    Inputs: ``per_slot`` [C, B, 6] (conic, mean, ln o of the Gaussian in each slot; empty slots have ln o
    far below ln(1/255)), ``features`` [C, B, 5] ``(r, g, b, z, 1)``; the rest are constants.
    Output: ``sum_b w_bp f_b`` [C, P, 5] per chunk.
    """

    @staticmethod
    def forward(ctx, per_slot, features, tile_centres, monomials, lower, chunk_first, chunk_last, blocks):
        coefficients, ex, ey = _log_alpha_coefficients(per_slot, tile_centres)
        out = features.new_empty(features.shape[0], monomials.shape[1], features.shape[2])
        for c0, c1 in blocks:
            state = _chunk_state(coefficients[c0:c1], monomials, lower, chunk_first[c0:c1] - c0)
            torch.matmul(state.weight.transpose(1, 2), features[c0:c1], out=out[c0:c1])
        ctx.save_for_backward(per_slot, features, coefficients, ex, ey, monomials, lower, chunk_first, chunk_last)
        ctx.blocks = blocks
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):  # grad_out [C, P, 5]
        per_slot, features, coefficients, ex, ey, monomials, lower, chunk_first, chunk_last = ctx.saved_tensors
        grad_coefficients = torch.empty_like(coefficients)
        grad_features = torch.empty_like(features)
        upper = lower.T.triu(1)  # strictly later slots of the chunk
        max_alpha = _max_alpha(features.dtype)
        for c0, c1 in ctx.blocks:
            first, last = chunk_first[c0:c1] - c0, chunk_last[c0:c1] - c0
            alpha, one_minus, transmittance, weight = _chunk_state(coefficients[c0:c1], monomials, lower, first)
            grad = grad_out[c0:c1]
            torch.matmul(weight, grad, out=grad_features[c0:c1])
            grad_weight = features[c0:c1] @ grad.transpose(1, 2)  # [c, B, P]
            # w = alpha T with ln T = sum of ln(1 - alpha) over the earlier kept Gaussians of the tile.
            grad_log_before = grad_weight * weight  # dL / d ln T
            grad_alpha = grad_weight.mul_(transmittance)
            grad_log_keep = upper @ grad_log_before
            grad_log_keep += _in_tile_sums(grad_log_before.sum(1), first, last, later=True).to(alpha.dtype)[:, None, :]
            grad_alpha.addcdiv_(grad_log_keep, one_minus, value=-1.0)
            # alpha = exp(ln o - sigma): d alpha = alpha d(ln o - sigma), none where capped at 0.999 (as
            # gsplat) or skipped (alpha = 0). threshold(-alpha, -0.999, 0) is -alpha below the cap, else 0.
            capped = torch.nn.functional.threshold_(torch.neg(alpha, out=grad_log_before), -max_alpha, 0.0)
            torch.matmul(grad_alpha.mul_(capped), monomials.T, out=grad_coefficients[c0:c1])
        grad_per_slot = _log_alpha_coefficients_vjp(grad_coefficients.neg_(), per_slot, ex, ey)
        return grad_per_slot, grad_features, None, None, None, None, None, None


@functools.cache
def _alpha_floor(dtype: torch.dtype) -> float:
    """The largest value below 1/255 in ``dtype``: ``threshold(x, it)`` keeps exactly ``x >= 1/255``."""
    return float(torch.nextafter(torch.tensor(ALPHA_THRESHOLD, dtype=dtype), torch.tensor(0.0, dtype=dtype)))


@functools.cache
def _max_alpha(dtype: torch.dtype) -> float:
    """``exp(ln 0.999)`` as the forward pass computes it in ``dtype`` (the capped value)."""
    return float(torch.tensor(_LOG_MAX_ALPHA, dtype=dtype).exp())


def composite_tiled(
    projection: Projection,  # means2d [N, 2], depths [N], conics [N, 3], radii [N, 2]
    opacities: Tensor,  # [N] in [0, 1]
    colors: Tensor,  # [N, 3]
    width: int,
    height: int,
    background: Tensor | None = None,  # [3]; None = black
    *,
    depth_mode: DepthMode = "D",
    tile_size: int = TILE_SIZE,
    chunk: int = CHUNK,
    block_elements: int = BLOCK_ELEMENTS,
) -> Render:
    """The rules of :func:`composite_reference`, vectorised over (chunk of a tile's Gaussians, slot, pixel).

    Each tile's depth-sorted list is cut into chunks of ``chunk`` slots ([C, B]). For all slots and
    the tile's P = tile_size^2 pixels at once: ``ln o - sigma`` as one matrix product of per-slot
    quadratic coefficients [C, B, 6] with the pixel monomials [6, P]; alpha; ``ln(1 - alpha)``; its
    inclusive prefix sum over the chunk as a product with a triangular [B, B] matrix, plus the sums of
    the tile's earlier chunks (a float64 cumulative sum over chunks). That gives ``T`` before each
    Gaussian, the done rule as ``ln T_after > ln 1e-4``, the weights ``w = alpha T`` and, per chunk,
    ``w^T @ (r, g, b, z, 1)``, added into the tiles; ``alpha = sum w`` (= 1 - T by telescoping).
    Blocks of whole tiles (about ``block_elements`` slot-pixels) are processed one after the other, so
    that these passes run in cache; the backward pass recomputes a block's state rather than storing it.

    Two departures from the letter of the rules, both at rounding level: ``sigma < 0`` is not skipped
    (the projection's conics are positive definite, so only the rounding of the polynomial form can
    give it, within ~1e-3 px of a mean, where alpha = o exp(-sigma) ~ o is the continuous answer); and
    ``1 - T`` comes out as ``sum w`` (in float32 T itself then has an absolute error ~1e-7, large
    relative to a T near the 1e-4 floor; only the background term sees it).
    """
    _check_projected(projection, opacities, colors, background, width, height)
    for name, value in (("tile_size", tile_size), ("chunk", chunk), ("block_elements", block_elements)):
        assert isinstance(value, int) and value > 0, f"{name} must be a positive int, got {value!r}"
    means2d, depths, conics, radii = projection
    dtype, device = means2d.dtype, means2d.device
    tiles_x, tiles_y = -(-width // tile_size), -(-height // tile_size)
    # alpha <= o, so o < 1/255 is always skipped (and gsplat's projection culls it when given opacities).
    visible = torch.nonzero((radii > 0).all(-1) & (opacities.detach() >= ALPHA_THRESHOLD)).flatten()
    # Per visible Gaussian: (r, g, b, z, 1) and (conic a, b, c, mean u, v, ln o).
    features = torch.index_select(torch.cat([colors, depths[:, None], torch.ones_like(depths)[:, None]], -1), 0, visible)
    visible_opacities = torch.index_select(opacities, 0, visible)
    shape = torch.cat([torch.index_select(torch.cat([conics, means2d], -1), 0, visible), torch.log(visible_opacities)[:, None]], -1)
    layout = _layout(
        shape[:, 3:5].detach(), shape[:, :3].detach(), torch.index_select(radii, 0, visible),
        torch.index_select(depths, 0, visible).detach(), visible_opacities.detach(),
        width, height, tile_size, chunk, block_elements,
    )
    if layout.slot_gaussian.shape[0] == 0:
        image = torch.zeros(height, width, 5, dtype=dtype, device=device) + 0 * features.sum()
        return _finish(image, background, depth_mode)

    # Per visible Gaussian, plus a last row for the empty slot (ln o far below ln(1/255): alpha = 0).
    empty = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, _LOG_ALPHA_FLOOR - 10.0]], dtype=dtype, device=device)
    slots = layout.slot_gaussian  # [C, B]
    n_chunks = slots.shape[0]
    per_slot = torch.index_select(torch.cat([shape, empty]), 0, slots.flatten()).view(n_chunks, chunk, 6)
    centre_offset = (tile_size - 1) / 2
    tile_centres = torch.stack(
        [layout.chunk_tile % tiles_x, layout.chunk_tile // tiles_x], -1
    ).to(dtype) * tile_size + centre_offset  # [C, 2] (u, v) of each chunk's tile centre, project frame
    offsets = torch.arange(tile_size, dtype=dtype, device=device) - centre_offset
    dv, du = torch.meshgrid(offsets, offsets, indexing="ij")
    du, dv = du.flatten(), dv.flatten()
    monomials = torch.stack([du * du, dv * dv, du * dv, du, dv, torch.ones_like(du)])  # [6, P]
    lower = torch.tril(torch.ones(chunk, chunk, dtype=dtype, device=device))
    padded = torch.index_select(torch.cat([features, torch.zeros(1, 5, dtype=dtype, device=device)]), 0, slots.flatten())
    padded = padded.view(n_chunks, chunk, 5)  # [C, B, 5]
    per_chunk = _Composite.apply(
        per_slot, padded, tile_centres, monomials, lower, layout.chunk_first, layout.chunk_last, layout.blocks
    )
    per_tile = torch.zeros(tiles_x * tiles_y, tile_size * tile_size, 5, dtype=dtype, device=device)
    per_tile = per_tile.index_add(0, layout.chunk_tile, per_chunk)
    image = (
        per_tile.reshape(tiles_y, tiles_x, tile_size, tile_size, 5)
        .permute(0, 2, 1, 3, 4)
        .reshape(tiles_y * tile_size, tiles_x * tile_size, 5)[:height, :width]
    )
    return _finish(image, background, depth_mode)


def rasterize(
    means: Tensor,  # [N, 3] world frame
    quats: Tensor,  # [N, 4] (w, x, y, z) or [N, 3, 3] rotation matrices
    scales: Tensor,  # [N, 3] standard deviations (not logs)
    opacities: Tensor,  # [N] in [0, 1] (not logits)
    colors: Tensor,  # [N, 3]
    camera_to_world: Tensor,  # [4, 4]
    K: Tensor,  # [3, 3] project pixel frame
    width: int,
    height: int,
    background: Tensor | None = None,  # [3]; None = black
    *,
    near: float = NEAR_PLANE,
    far: float = FAR_PLANE,
    eps2d: float = EPS2D,
    depth_mode: DepthMode = "D",
    tile_size: int = TILE_SIZE,
    chunk: int = CHUNK,
    block_elements: int = BLOCK_ELEMENTS,
) -> Render:
    """Render one view on any device with the tiled torch compositor (gsplat's rules; differentiable in
    every tensor argument). Radii use gsplat's opacity-aware extent, as its ``rasterization`` does."""
    _check_scene(means, quats, scales, opacities, colors, background)
    projection = project_gaussians(
        means, quats, scales, camera_to_world, K, width, height, opacities=opacities, near=near, far=far, eps2d=eps2d
    )
    return composite_tiled(
        projection, opacities, colors, width, height, background, depth_mode=depth_mode, tile_size=tile_size, chunk=chunk,
        block_elements=block_elements,
    )


def rasterize_reference(
    means: Tensor,  # [N, 3]
    quats: Tensor,  # [N, 4] (w, x, y, z) or [N, 3, 3]
    scales: Tensor,  # [N, 3]
    opacities: Tensor,  # [N]
    colors: Tensor,  # [N, 3]
    camera_to_world: Tensor,  # [4, 4]
    K: Tensor,  # [3, 3]
    width: int,
    height: int,
    background: Tensor | None = None,  # [3]
    *,
    near: float = NEAR_PLANE,
    far: float = FAR_PLANE,
    eps2d: float = EPS2D,
    depth_mode: DepthMode = "D",
) -> Render:
    """:func:`rasterize` with :func:`composite_reference`, which visits every Gaussian between the near
    and far planes at every pixel (no radius or image-overlap culling): slow, for tests."""
    _check_scene(means, quats, scales, opacities, colors, background)
    projection = project_gaussians(means, quats, scales, camera_to_world, K, width, height, near=near, far=far, eps2d=eps2d)
    include = (projection.depths > near) & (projection.depths < far)
    return composite_reference(
        projection, opacities, colors, width, height, background, include=include.detach(), depth_mode=depth_mode
    )


def gsplat_available() -> bool:
    try:
        import gsplat  # noqa: F401
    except ImportError:
        return False
    return True


def render(
    means: Tensor,  # [N, 3] world frame
    quats: Tensor,  # [N, 4] (w, x, y, z) or [N, 3, 3] rotation matrices
    scales: Tensor,  # [N, 3]
    opacities: Tensor,  # [N]
    colors: Tensor,  # [N, 3]
    camera_to_world: Tensor,  # [4, 4]
    K: Tensor,  # [3, 3] project pixel frame
    width: int,
    height: int,
    background: Tensor | None = None,  # [3]
    *,
    near: float = NEAR_PLANE,
    far: float = FAR_PLANE,
    eps2d: float = EPS2D,
    depth_mode: DepthMode = "D",
    backend: Literal["auto", "torch", "gsplat"] = "auto",
) -> Render:
    """Render with gsplat's CUDA ``rasterization`` when the tensors are on CUDA and gsplat is installed
    (``backend="auto"``), else with :func:`rasterize`. Same arguments, conventions and outputs either way:
    ``K`` is shifted by +0.5 px for gsplat, the pose inverted to its view matrix, depth rendered as
    gsplat's ``"RGB+D"`` / ``"RGB+ED"`` extra channel. The gsplat path needs float32 CUDA tensors; it
    is not exercised by the CPU test suite.
    """
    assert backend in ("auto", "torch", "gsplat"), f"backend is 'auto', 'torch' or 'gsplat', got {backend!r}"
    use_gsplat = backend == "gsplat" or (backend == "auto" and means.is_cuda and gsplat_available())
    if not use_gsplat:
        return rasterize(
            means, quats, scales, opacities, colors, camera_to_world, K, width, height, background,
            near=near, far=far, eps2d=eps2d, depth_mode=depth_mode,
        )
    return _render_gsplat(
        means, quats, scales, opacities, colors, camera_to_world, K, width, height, background,
        near=near, far=far, eps2d=eps2d, depth_mode=depth_mode,
    )


def _render_gsplat(
    means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, colors: Tensor, camera_to_world: Tensor,
    K: Tensor, width: int, height: int, background: Tensor | None, *, near: float, far: float, eps2d: float,
    depth_mode: DepthMode,
) -> Render:
    from gsplat import rasterization

    _check_scene(means, quats, scales, opacities, colors, background)
    check_image_size(width, height)
    n, dtype, device = means.shape[0], means.dtype, means.device
    view = world_to_camera_matrix(camera_to_world, None, dtype, device)
    k = gsplat_intrinsics(K.to(device=device, dtype=dtype))
    if quats.ndim == 3:
        _check("quats (rotation matrices)", quats, (n, 3, 3), dtype)
        orientation = {"quats": None, "scales": None, "covars": covariances(quats, scales)}
    else:
        _check("quats", quats, (n, 4), dtype)
        orientation = {"quats": quats, "scales": scales}
    renders, alphas, _ = rasterization(
        means=means,
        opacities=opacities,
        colors=colors,
        viewmats=view[None],
        Ks=k[None],
        width=width,
        height=height,
        near_plane=near,
        far_plane=far,
        eps2d=eps2d,
        backgrounds=None if background is None else background[None],
        render_mode="RGB+ED" if depth_mode == "ED" else "RGB+D",
        rasterize_mode="classic",
        **orientation,
    )
    return Render(renders[0, ..., :3], renders[0, ..., 3], alphas[0, ..., 0])
