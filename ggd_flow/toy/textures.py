"""Surface textures of the toy scene: procedural noise mixed with photographic crops, and their sampling.

A texture is an albedo image (RGB in [0, 1]) with a physical texel size, tiled over a surface
with mirrored repeats (seamless without being tileable by construction). It carries a mip pyramid
so that distant or slanted surfaces are sampled at a resolution matching the pixel footprint:
point-sampling a detailed texture far away would alias, and aliasing differs between viewpoints,
which would break the photometric consistency the toy data must have.

The photographs are the CC0 / public-domain images bundled inside scikit-image's package
(``skimage/data/*.png``); they are read from the installed package and never downloaded.
"""

from __future__ import annotations

import importlib.resources
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

PHOTOS = {name: f"{name}.png" for name in ("brick", "grass", "gravel", "coffee", "chelsea", "astronaut", "camera", "moon")}
PHOTOS["rocket"] = "rocket.jpg"
"""Photographic texture sources: name -> file in ``skimage/data``."""

MATERIALS = ("brick", "plaster", "wood", "gravel", "ceiling", "photo")
"""Surface materials :func:`material_texture` can make."""


@dataclass(frozen=True)
class Texture:
    """An albedo texture and its mip pyramid."""

    levels: tuple[np.ndarray, ...]
    """Mip levels, each ``[h_l, w_l, 3]`` float32 in [0, 1]; level ``l`` is ``2**l`` times coarser."""
    texel_m: float
    """Size of one level-0 texel on the surface, metres."""


@lru_cache(maxsize=None)
def photo(name: str) -> np.ndarray:
    """A bundled scikit-image photograph as ``[h, w, 3]`` float32 RGB in [0, 1] (read-only, cached)."""
    if name not in PHOTOS:
        raise ValueError(f"unknown texture photo '{name}'; known: {', '.join(PHOTOS)}")
    data = (importlib.resources.files("skimage.data") / PHOTOS[name]).read_bytes()
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)  # [h, w, 3] BGR uint8
    assert image is not None, f"skimage/data/{PHOTOS[name]} is not a readable image"
    rgb = np.ascontiguousarray(image[:, :, ::-1], dtype=np.float32) / 255.0
    rgb.setflags(write=False)
    return rgb


def photo_crop(rng: np.random.Generator, name: str, size: int) -> np.ndarray:
    """A random square crop of a photo, resized to ``[size, size, 3]`` float32."""
    image = photo(name)
    height, width = image.shape[:2]
    side = int(rng.integers(min(height, width) // 2, min(height, width) + 1))
    top = int(rng.integers(0, height - side + 1))
    left = int(rng.integers(0, width - side + 1))
    crop = image[top:top + side, left:left + side]
    interpolation = cv2.INTER_AREA if side > size else cv2.INTER_CUBIC
    return cv2.resize(crop, (size, size), interpolation=interpolation)


def fractal_noise(rng: np.random.Generator, size: int, channels: int, exponent: float) -> np.ndarray:
    """Periodic fractal noise ``[size, size, channels]`` float32 with zero mean and unit std.

    White noise shaped by a ``1 / f**exponent`` amplitude spectrum (all octaves at once): 1.0 gives
    cloudy stains, 0.5 fine grain. Periodic, so it tiles without seams.
    """
    white = rng.standard_normal((channels, size, size), dtype=np.float32)
    shaped = np.fft.irfft2(np.fft.rfft2(white) * _spectrum_filter(size, exponent), s=(size, size))
    shaped -= shaped.mean(axis=(1, 2), keepdims=True)
    shaped /= shaped.std(axis=(1, 2), keepdims=True)
    return np.moveaxis(shaped, 0, -1).astype(np.float32)


@lru_cache(maxsize=None)
def _spectrum_filter(size: int, exponent: float) -> np.ndarray:
    """``[size, size // 2 + 1]`` amplitude ``1 / f**exponent`` on the rfft2 grid, 0 at f = 0 (zero mean)."""
    radius = np.sqrt(np.fft.fftfreq(size)[:, None] ** 2 + np.fft.rfftfreq(size)[None, :] ** 2)
    radius[0, 0] = np.inf
    gain = (1.0 / radius ** exponent).astype(np.float32)
    gain.setflags(write=False)
    return gain


def make_texture(albedo: np.ndarray, texel_m: float) -> Texture:
    """A texture (with its mip pyramid) from a level-0 albedo ``[h, w, 3]`` (values clipped to [0, 1])."""
    assert albedo.ndim == 3 and albedo.shape[2] == 3, f"albedo is [h, w, 3], got {albedo.shape}"
    levels = [np.clip(albedo, 0.0, 1.0).astype(np.float32)]
    while min(levels[-1].shape[:2]) >= 8:
        previous = levels[-1]
        h, w = previous.shape[0] // 2 * 2, previous.shape[1] // 2 * 2
        levels.append(0.25 * (previous[0:h:2, 0:w:2] + previous[1:h:2, 0:w:2]
                              + previous[0:h:2, 1:w:2] + previous[1:h:2, 1:w:2]))
    return Texture(levels=tuple(levels), texel_m=float(texel_m))


def material_texture(rng: np.random.Generator, material: str, size: int = 512) -> Texture:
    """A random texture of one of the scene's materials (``MATERIALS``)."""
    stains = fractal_noise(rng, size, 1, 1.2)  # [size, size, 1]
    grain = fractal_noise(rng, size, 3, 0.6)  # [size, size, 3]
    tint = rng.uniform(0.55, 1.0, 3).astype(np.float32)
    if material == "brick":
        clay = np.array([rng.uniform(0.8, 1.0), rng.uniform(0.45, 0.7), rng.uniform(0.3, 0.5)], np.float32)
        courses = photo_crop(rng, "brick", size).mean(axis=2, keepdims=True).transpose(1, 0, 2)  # photo's bricks stand up
        albedo = courses * clay * 1.3 * (1.0 + 0.12 * stains) + 0.03 * grain
        texel_m = 0.002  # bricks of 7-14 cm x 20-40 cm
    elif material == "plaster":
        speckle = photo_crop(rng, str(rng.choice(["gravel", "moon"])), size).mean(axis=2, keepdims=True)
        albedo = (0.55 + 0.25 * speckle) * tint * (1.0 + 0.15 * stains) + 0.04 * grain
        texel_m = 0.006
    elif material == "wood":
        albedo = _wood_planks(rng, size, stains, grain)
        texel_m = 0.004
    elif material == "gravel":
        base = photo_crop(rng, str(rng.choice(["gravel", "grass"])), size)
        albedo = base * tint * 1.2 * (1.0 + 0.1 * stains) + 0.03 * grain
        texel_m = 0.004
    elif material == "ceiling":
        albedo = 0.75 * tint ** 0.3 * (1.0 + 0.06 * stains) + 0.04 * grain
        texel_m = 0.008
    elif material == "photo":
        base = photo_crop(rng, str(rng.choice(["coffee", "chelsea", "astronaut", "rocket", "camera", "grass"])), size)
        albedo = base * (0.6 + 0.4 * tint) * (1.0 + 0.12 * stains) * _fine_detail(rng, size) + 0.04 * grain
        texel_m = 0.003
    else:
        raise ValueError(f"unknown material '{material}'; known: {', '.join(MATERIALS)}")
    return make_texture(0.85 * albedo, texel_m)


def _fine_detail(rng: np.random.Generator, size: int, repeats: int = 4) -> np.ndarray:
    """``[size, size, 1]`` multiplicative detail around 1: a small grey photo crop repeated ``repeats`` times
    per side (mirrored, so without seams), to give large smooth photo regions a fine surface grain."""
    tile = photo_crop(rng, str(rng.choice(["gravel", "grass", "moon"])), size // (2 * repeats)).mean(axis=2)
    block = np.block([[tile, tile[:, ::-1]], [tile[::-1, :], tile[::-1, ::-1]]])
    detail = np.tile(block, (repeats, repeats))[:size, :size, None]
    return 1.0 + 0.5 * (detail - detail.mean())


def _wood_planks(rng: np.random.Generator, size: int, stains: np.ndarray, grain: np.ndarray) -> np.ndarray:
    """Floor planks along the texture's columns: grain lines, per-plank shade and dark seams."""
    planks = int(rng.integers(4, 7))
    rows = np.arange(size, dtype=np.float32)[:, None]
    cols = np.arange(size, dtype=np.float32)[None, :]
    plank_of_row = (rows * planks // size).astype(int)
    plank_shade = rng.uniform(0.75, 1.1, planks).astype(np.float32)[plank_of_row]
    warp = 6.0 * stains[:, :, 0]
    lines = 0.5 + 0.5 * np.sin(2 * np.pi * (rows + warp) / rng.uniform(5.0, 9.0) + 0.02 * cols)
    seam = (np.abs((rows + 0.5) * planks / size - np.round((rows + 0.5) * planks / size)) < 0.02)
    brown = np.array([0.62, 0.42, 0.25], np.float32) * rng.uniform(0.8, 1.15, 3).astype(np.float32)
    shade = plank_shade * (0.8 + 0.2 * lines) * np.where(seam, 0.45, 1.0)
    return shade[:, :, None] * brown * (1.0 + 0.08 * stains) + 0.03 * grain


def sample_texture(texture: Texture, coords_m: np.ndarray, footprint_m: np.ndarray) -> np.ndarray:
    """Trilinear mip-mapped lookup: albedo ``[N, 3]`` at surface points ``coords_m [N, 2]`` (metres).

    ``footprint_m [N]`` is the size of a pixel on the surface; the mip level is the one whose
    texels are that size (level 0 when the texture is coarser than the pixels).
    """
    assert coords_m.ndim == 2 and coords_m.shape[1] == 2, f"coords_m is [N, 2], got {coords_m.shape}"
    assert footprint_m.shape == coords_m.shape[:1], f"footprint_m is [N], got {footprint_m.shape}"
    top = len(texture.levels) - 1
    lod = np.clip(np.log2(np.maximum(footprint_m, 1e-9) / texture.texel_m), 0.0, top)
    base = np.minimum(np.floor(lod).astype(np.int64), max(top - 1, 0))
    blend = (lod - base).astype(np.float32)[:, None]
    out = np.empty((coords_m.shape[0], 3), np.float32)
    for level in np.unique(base):
        rows = np.nonzero(base == level)[0]
        fine = _bilinear(texture.levels[level], coords_m[rows] / (texture.texel_m * 2.0 ** level))
        if level + 1 <= top:
            coarse = _bilinear(texture.levels[level + 1], coords_m[rows] / (texture.texel_m * 2.0 ** (level + 1)))
            out[rows] = fine + blend[rows] * (coarse - fine)
        else:
            out[rows] = fine
    return out


def _bilinear(image: np.ndarray, coords_texels: np.ndarray) -> np.ndarray:
    """Bilinear sample ``[N, 3]`` of ``image [h, w, 3]`` at ``coords_texels [N, 2]`` (column, row), mirrored tiling."""
    height, width = image.shape[:2]
    x = coords_texels[:, 0] - 0.5  # texel centres sit at half-integer coordinates
    y = coords_texels[:, 1] - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0).astype(np.float32)[:, None]
    fy = (y - y0).astype(np.float32)[:, None]
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    c0, c1 = _mirror(x0, width), _mirror(x0 + 1, width)
    r0, r1 = _mirror(y0, height) * width, _mirror(y0 + 1, height) * width
    # Rows of the flattened image: one take per corner is 3x faster than 2-D fancy indexing, same values.
    texels = image.reshape(-1, image.shape[2])
    top_left, top_right = texels.take(r0 + c0, axis=0), texels.take(r0 + c1, axis=0)
    bottom_left, bottom_right = texels.take(r1 + c0, axis=0), texels.take(r1 + c1, axis=0)
    top = top_left + fx * (top_right - top_left)
    bottom = bottom_left + fx * (bottom_right - bottom_left)
    return top + fy * (bottom - top)


def _mirror(index: np.ndarray, n: int) -> np.ndarray:
    """Mirrored-repeat index into ``[0, n)``: 0 1 .. n-1 n-1 .. 1 0 0 1 .."""
    wrapped = np.mod(index, 2 * n)
    return np.where(wrapped >= n, 2 * n - 1 - wrapped, wrapped)
