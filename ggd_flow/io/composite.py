"""Composite sequences: moving DAVIS objects pasted onto a real static sequence (TUM layout), or onto another DAVIS sequence.

Each object is a DAVIS 2016 foreground object cut out by its annotated mask, from a run of
consecutive DAVIS frames (so it deforms and moves as in its video), scaled so that the objects
together cover about a target fraction of the frame, and carried across the image by a slow
straight drift drawn from the seed (of a few seeded candidates, the one where it overlaps the
objects before it least). The same config and inputs give byte-identical files.

The background's raw images are distorted (TUM freiburg2). Objects are placed in the ideal pinhole
image of the camera's K and sampled into the raw pixel grid through the lens model, as a real
object would be imaged; their masks are written in the same raw grid, so ingest undistorts frames
and masks alike and the objects come out with their DAVIS (pinhole) shape.

Layout of the output folder (read as ``source: tum``)::

    rgb/<stem>.png     the composited frames (stems of the background's images)
    masks/<stem>.png   255 = pasted object (moving), 0 = static background
    rgb.txt            the background's timestamps
    groundtruth.txt    camera.yaml   copied from the background
    composite.json     config, DAVIS frames used (inclusive runs), scales, drifts, mean coverage
                       (the stamp; written last)

:func:`write_davis_composite` pastes onto a DAVIS sequence instead (training data for the motion
model: real backgrounds with a real object of their own and a second, pasted one). It writes a
DAVIS root holding one sequence, named after the folder: ``JPEGImages/480p/<name>/%05d.jpg`` and
``Annotations/480p/<name>/%05d.png``, the background's own annotation united with the pasted
masks (both move), and ``composite.json`` at the root, written last.

The algorithm functions (:func:`cut_out`, :func:`paste_objects`, :func:`plan_tracks`, ...) work in
memory; the two writers read the inputs and write their folder crash-safely.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.io.camera import CAMERA_FILE_NAME, CameraModel, load_camera_file
from ggd_flow.io.davis import DAVIS_QUALITY, davis_sequences, list_davis_sequence
from ggd_flow.io.images import read_color_image, read_mask_png
from ggd_flow.io.sources import MASKS_FOLDER
from ggd_flow.io.toy_writer import swap_into_place
from ggd_flow.io.tum import parse_list_file

STAMP_FILE = "composite.json"
GENERATOR_VERSION = 1
MAX_OBJECTS = 8
BORDER_MARGIN = 2
"""Pixels: a DAVIS mask this close to its frame's edge is cut off by that frame."""
SPLIT_PIECE = 0.02
"""A mask whose second-largest piece has this fraction of its area is split by an occluder."""
_PLACEMENT_STREAM, _START_STREAM = 0, 1
"""Separate random streams, so that fixing ``start_frames`` leaves the placements unchanged."""
_CALIBRATION_STEPS = 12
_CALIBRATION_FRAMES = 60
"""Coverage is calibrated on at most this many evenly spaced frames (long backgrounds stay fast)."""
_OUTSIDE = 0.2
"""Fraction of an object's run (its box over all frames) that may lie outside the frame on either
side: DAVIS objects move a lot within their own frames, and keeping every run wholly inside would
pile large objects up in the middle."""
_CANDIDATES = 8
_OVERLAP_PROBES = 5
"""Frames on which the candidate positions of an object are compared for overlap."""
_LARGE_RUN = 0.8
"""A drawn start frame's run shows the object at least this large (mean area) relative to the largest run."""
_COVERAGE_TOLERANCE = 0.02
"""Relative: calibration stops once the mean coverage is this close to the target."""


PASTE_KEYS = {"objects": "sequences", "coverage": "coverage", "drift": "drift", "seed": "seed",
              "object_scale": "object_scale", "start_frames": "start_frames", "feather": "feather"}
"""A DAVIS catalog entry's ``paste:`` keys -> :class:`CompositeConfig` fields (``objects``: a list of
DAVIS sequence names, one object from each)."""


def paste_config(options: object, where: str) -> "CompositeConfig":
    """The :class:`CompositeConfig` of a DAVIS entry's ``paste:`` mapping; CatalogError naming the key at fault."""
    if not isinstance(options, dict):
        raise CatalogError(f"{where}: 'paste' must be a mapping like {{objects: [dog], coverage: 0.12}}, got {options!r}")
    unknown = sorted(set(options) - set(PASTE_KEYS))
    if unknown:
        raise CatalogError(f"{where}: paste key '{unknown[0]}' is unknown; allowed: {', '.join(PASTE_KEYS)}")
    objects = options.get("objects")
    if not isinstance(objects, list) or not objects or not all(isinstance(o, str) and o for o in objects):
        raise CatalogError(f"{where}: paste needs 'objects', a list of DAVIS sequence names (one object each), got {objects!r}")
    fields = {PASTE_KEYS[key]: tuple(value) if isinstance(value, list) else value for key, value in options.items()}
    try:
        return CompositeConfig(**{**fields, "objects": len(objects)})
    except InputDataError as exc:
        raise CatalogError(f"{where}: paste: {exc}") from None


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check(ok: bool, key: str, value: object, expected: str) -> None:
    if not ok:
        raise InputDataError(f"composite option '{key}' = {value!r} is invalid: expected {expected}")


@dataclass(frozen=True)
class CompositeConfig:
    """Everything that determines a composite besides its inputs."""

    sequences: tuple[str, ...] = ("breakdance", "dog")
    """DAVIS 2016 sequences to take objects from; object i uses ``sequences[i % len(sequences)]``
    (a sequence used twice gives two objects from different runs of its video). The defaults look
    plausible indoors: a dancer and a retriever (``libby``, the other dog, is occluded by grass and
    a pole in most frames, which shows as holes)."""
    objects: int = 1
    """Number of pasted objects (1 to 8)."""
    coverage: float = 0.12
    """Target mean fraction of the frame covered by the objects' union mask."""
    seed: int = 0
    """Random seed of the start frames (when not given), positions and drifts."""
    object_scale: tuple[float, ...] = ()
    """Relative linear size of each object (one value per object) on top of its size in its DAVIS
    video; empty: all 1, the objects keep the relative sizes they have in their videos (and are all
    resampled alike)."""
    start_frames: tuple[int, ...] = ()
    """First DAVIS frame of each object (one per object); empty: drawn from the seed among the runs
    where the object pastes well (see :func:`is_spoiled`) and is large."""
    drift: float = 0.2
    """Length of each object's straight drift over the sequence, as a fraction of the frame width
    (on top of its own DAVIS motion); shortened where the frame has no room for it."""
    feather: float = 1.5
    """Soft edge, pixels: opacity rises from 0.5 at an object's outermost pixels to 1 this far inside."""

    def __post_init__(self) -> None:
        _check(isinstance(self.sequences, tuple) and len(self.sequences) > 0
               and all(isinstance(s, str) and s.strip() for s in self.sequences),
               "sequences", self.sequences, "one or more DAVIS sequence names, e.g. breakdance,dog")
        _check(_is_int(self.objects) and 1 <= self.objects <= MAX_OBJECTS, "objects", self.objects,
               f"an integer between 1 and {MAX_OBJECTS}")
        _check(_is_number(self.coverage) and 0.0 < self.coverage <= 0.8, "coverage", self.coverage,
               "a fraction of the frame above 0 and at most 0.8")
        _check(_is_int(self.seed) and self.seed >= 0, "seed", self.seed, "a non-negative integer")
        _check(isinstance(self.object_scale, tuple) and len(self.object_scale) in (0, self.objects)
               and all(_is_number(s) and s > 0 for s in self.object_scale),
               "object_scale", self.object_scale, f"nothing, or {self.objects} positive numbers (one per object)")
        _check(isinstance(self.start_frames, tuple) and len(self.start_frames) in (0, self.objects)
               and all(_is_int(s) and s >= 0 for s in self.start_frames),
               "start_frames", self.start_frames, f"nothing, or {self.objects} frame numbers >= 0 (one per object)")
        _check(_is_number(self.drift) and 0.0 <= self.drift <= 1.0, "drift", self.drift, "a fraction of the frame width between 0 and 1")
        _check(_is_number(self.feather) and 0.1 <= self.feather <= 10.0, "feather", self.feather, "pixels between 0.1 and 10")

    def object_sequences(self) -> list[str]:
        """The DAVIS sequence of each object."""
        return [self.sequences[i % len(self.sequences)] for i in range(self.objects)]


@dataclass(frozen=True)
class Cutout:
    """An object cut out of one source frame: the bounding box of its mask."""

    rgb: np.ndarray  # [h, w, 3] uint8
    mask: np.ndarray  # [h, w] bool
    corner: tuple[int, int] = (0, 0)
    """``(x, y)`` of the crop's top-left pixel in the frame it was cut from."""


@dataclass(frozen=True)
class Placement:
    """Where a cutout goes, in the pinhole image plane of the target frame (pixel edges: the
    top-left pixel spans 0..1)."""

    x: float
    """Left edge of the scaled cutout."""
    y: float
    """Top edge of the scaled cutout."""
    scale: float
    """Target pixels per cutout pixel."""


@dataclass(frozen=True)
class ObjectTrack:
    """One object's size and drift: at frame t its source frame, scaled by ``scale`` about the
    source frame's origin, is shifted by the point between ``start`` and ``end`` reached at t."""

    scale: float
    start: tuple[float, float]
    """``(x, y)`` shift at the first frame, target pixels."""
    end: tuple[float, float]
    """``(x, y)`` shift at the last frame."""

    def placement(self, cutout: Cutout, t: int, frames: int) -> Placement:
        """Where ``cutout`` (the object at frame ``t`` of ``frames``) goes."""
        u = t / (frames - 1) if frames > 1 else 0.0
        shift_x = self.start[0] + (self.end[0] - self.start[0]) * u
        shift_y = self.start[1] + (self.end[1] - self.start[1]) * u
        return Placement(shift_x + self.scale * cutout.corner[0], shift_y + self.scale * cutout.corner[1], self.scale)


def cut_out(image: np.ndarray, mask: np.ndarray) -> Cutout | None:
    """The object of one source frame cropped to its mask's bounding box; None when the mask is empty.

    image: [H, W, 3] uint8; mask: [H, W] bool.
    """
    assert image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8, f"image is [H, W, 3] uint8, got {image.shape} {image.dtype}"
    assert mask.shape == image.shape[:2] and mask.dtype == bool, f"mask is [H, W] bool like the image, got {mask.shape} {mask.dtype}"
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return None
    y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    return Cutout(image[y0:y1, x0:x1].copy(), mask[y0:y1, x0:x1].copy(), (int(x0), int(y0)))


def is_spoiled(mask: np.ndarray) -> bool:
    """True when a source frame's object would not paste well: absent, within ``BORDER_MARGIN``
    pixels of its frame's edge (cut off by it), or split by an occluder (a second piece of at least
    ``SPLIT_PIECE`` of its area; both show as straight cuts or holes once pasted). mask: [H, W] bool."""
    assert mask.ndim == 2, f"mask is [H, W], got {mask.shape}"
    area = int(mask.sum())
    if area == 0 or int(mask[BORDER_MARGIN:-BORDER_MARGIN, BORDER_MARGIN:-BORDER_MARGIN].sum()) != area:
        return True
    _, _, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8))
    pieces = np.sort(stats[1:, cv2.CC_STAT_AREA])
    return pieces.size > 1 and pieces[-2] >= SPLIT_PIECE * area


def pinhole_coordinates(intrinsics: np.ndarray, distortion: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``[H, W, 2]`` float32: the ``(x, y)`` each raw (distorted) pixel sees in the ideal pinhole
    image with the camera's own K (where undistorting to that K moves it).

    intrinsics: [3, 3]; distortion: [D] OpenCV coefficients; size: ``(H, W)``.
    """
    assert intrinsics.shape == (3, 3), f"intrinsics is [3, 3], got {intrinsics.shape}"
    assert distortion.ndim == 1, f"distortion is [D], got {distortion.shape}"
    height, width = size
    rows, cols = np.mgrid[0:height, 0:width].astype(np.float64)
    raw = np.stack([cols.ravel(), rows.ravel()], axis=1)[:, None, :]
    pinhole = cv2.undistortPoints(raw, intrinsics, distortion, P=intrinsics)
    return pinhole.reshape(height, width, 2).astype(np.float32)


def davis_frame(start: int, t: int, length: int) -> int:
    """Source frame of target frame ``t`` for a run starting at ``start`` in a ``length``-frame
    sequence, played back and forth at the ends so the motion stays continuous for any length."""
    period = 2 * (length - 1)
    if period == 0:
        return 0
    k = (start + t) % period
    return k if k < length else period - k


def choose_start(spoiled: np.ndarray, area: np.ndarray, frames: int, rng: np.random.Generator) -> int:
    """A start frame for a run of ``frames`` frames, drawn uniformly among the runs with the fewest
    spoiled frames (:func:`is_spoiled`) where the object is at least ``_LARGE_RUN`` as large as in the largest of them
    (a small object would have to be enlarged more, and blur).

    Runs that fit the sequence come first: played backwards a running dog would moonwalk.
    spoiled: [L] bool per source frame; area: [L] the object's pixels per source frame.
    """
    assert spoiled.ndim == 1 and spoiled.size > 0 and area.shape == spoiled.shape, \
        f"spoiled and area are [L], got {spoiled.shape} and {area.shape}"
    length = spoiled.size
    starts = np.arange(length - frames + 1 if frames <= length else length)
    runs = np.array([[davis_frame(s, t, length) for t in range(frames)] for s in starts])  # [S, frames]
    counts, sizes = spoiled[runs].sum(axis=1), area[runs].mean(axis=1)
    clean = counts == counts.min()
    best = starts[clean & (sizes >= _LARGE_RUN * sizes[clean].max())]
    return int(best[rng.integers(best.size)])


def _source_maps(cutout: Cutout, placement: Placement) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Premultiplied colour and coverage to sample from, and their pixels per cutout pixel.

    Shrinking is done first with area averaging: bilinear sampling alone would alias.
    """
    coverage = cutout.mask.astype(np.float32)
    colour = cutout.rgb.astype(np.float32) * coverage[..., None]  # premultiplied: no DAVIS background bleeds into edges
    if placement.scale >= 1.0:
        return colour, coverage, 1.0, 1.0
    h, w = coverage.shape
    new_w, new_h = max(1, round(w * placement.scale)), max(1, round(h * placement.scale))
    colour = cv2.resize(colour, (new_w, new_h), interpolation=cv2.INTER_AREA)
    coverage = cv2.resize(coverage, (new_w, new_h), interpolation=cv2.INTER_AREA)
    return colour, coverage, new_w / w, new_h / h


def _pasted(cutout: Cutout, placement: Placement, size: tuple[int, int], pinhole_xy: np.ndarray | None, reach: float,
            with_colour: bool) -> tuple[tuple[slice, slice], np.ndarray, np.ndarray | None] | None:
    """One object in the target's raw grid: the window it touches, its mask there ([h', w'] bool)
    and its colour ([h', w', 3] float32, when asked). None when it lands outside the frame."""
    height, width = size
    s = placement.scale
    h, w = cutout.mask.shape
    # Raw pixels within `reach` (the largest lens displacement) of the pinhole rectangle.
    x0, x1 = max(0, math.floor(placement.x - reach - 1)), min(width, math.ceil(placement.x + w * s + reach + 1))
    y0, y1 = max(0, math.floor(placement.y - reach - 1)), min(height, math.ceil(placement.y + h * s + reach + 1))
    if x0 >= x1 or y0 >= y1:
        return None
    window = (slice(y0, y1), slice(x0, x1))
    if pinhole_xy is None:
        qy, qx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    else:
        qx, qy = pinhole_xy[window][..., 0], pinhole_xy[window][..., 1]
    colour, coverage, fx, fy = _source_maps(cutout, placement)
    map_x = ((qx + 0.5 - placement.x) * (fx / s) - 0.5).astype(np.float32)
    map_y = ((qy + 0.5 - placement.y) * (fy / s) - 0.5).astype(np.float32)
    sampled = cv2.remap(coverage, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    mask = sampled > 0.5
    if not mask.any():
        return None
    if not with_colour:
        return window, mask, None
    premultiplied = cv2.remap(colour, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return window, mask, premultiplied / np.maximum(sampled, 1e-6)[..., None]


def _check_inputs(size: tuple[int, int], cutouts: list[Cutout], placements: list[Placement], pinhole_xy: np.ndarray | None) -> float:
    """Shape checks shared by the paste functions; returns the lens' largest displacement in pixels."""
    assert len(cutouts) == len(placements), f"one placement per cutout, got {len(cutouts)} cutouts and {len(placements)} placements"
    for i, (cutout, placement) in enumerate(zip(cutouts, placements)):
        rgb, mask = cutout.rgb, cutout.mask
        assert rgb.ndim == 3 and rgb.shape[2] == 3 and rgb.dtype == np.uint8, f"cutout {i}: rgb is [h, w, 3] uint8, got {rgb.shape} {rgb.dtype}"
        assert mask.shape == rgb.shape[:2] and mask.dtype == bool, f"cutout {i}: mask is [h, w] bool like its rgb, got {mask.shape} {mask.dtype}"
        assert rgb.shape[0] > 0 and rgb.shape[1] > 0, f"cutout {i} is empty"
        assert math.isfinite(placement.scale) and placement.scale > 0, f"placement {i}: scale must be positive, got {placement.scale}"
    if pinhole_xy is None:
        return 0.0
    assert pinhole_xy.shape == (*size, 2) and pinhole_xy.dtype == np.float32, \
        f"pinhole_xy is [H, W, 2] float32 for a {size} frame, got {pinhole_xy.shape} {pinhole_xy.dtype}"
    rows, cols = np.mgrid[0:size[0], 0:size[1]]
    return float(max(np.abs(pinhole_xy[..., 0] - cols).max(), np.abs(pinhole_xy[..., 1] - rows).max()))


def paste_objects(background: np.ndarray, cutouts: list[Cutout], placements: list[Placement],
                  pinhole_xy: np.ndarray | None = None, feather: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """Paste ``cutouts`` (in order, later ones in front) onto a raw frame.

    background: [H, W, 3] uint8, the raw (distorted) frame; pinhole_xy: [H, W, 2] float32 from
    :func:`pinhole_coordinates`, None for an undistorted camera. Returns the composited frame
    [H, W, 3] uint8 and the union of the pasted masks [H, W] bool: the pixels the objects cover,
    at least half opaque (every other pixel is left bit-identical). Opacity is 0.5 at an object's
    outermost pixels and rises to 1 ``feather`` pixels inside, like an antialiased edge.
    """
    assert background.ndim == 3 and background.shape[2] == 3 and background.dtype == np.uint8, \
        f"background is [H, W, 3] uint8, got {background.shape} {background.dtype}"
    assert feather > 0, f"feather must be positive, got {feather}"
    size = background.shape[:2]
    reach = _check_inputs(size, cutouts, placements, pinhole_xy)
    frame = background.copy()
    union = np.zeros(size, bool)
    for cutout, placement in zip(cutouts, placements):
        pasted = _pasted(cutout, placement, size, pinhole_xy, reach, with_colour=True)
        if pasted is None:
            continue
        window, mask, colour = pasted
        inside = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)  # 1 on the outermost pixels
        alpha = np.clip(0.5 + 0.5 * (inside - 1.0) / feather, 0.5, 1.0)[mask][:, None]
        region = frame[window]
        region[mask] = np.clip(np.rint(alpha * colour[mask] + (1.0 - alpha) * region[mask]), 0, 255).astype(np.uint8)
        union[window] |= mask
    return frame, union


def union_mask(size: tuple[int, int], cutouts: list[Cutout], placements: list[Placement],
               pinhole_xy: np.ndarray | None = None) -> np.ndarray:
    """The mask :func:`paste_objects` would return, without compositing colour: [H, W] bool.

    size: ``(H, W)``; pinhole_xy: [H, W, 2] float32 or None.
    """
    reach = _check_inputs(size, cutouts, placements, pinhole_xy)
    union = np.zeros(size, bool)
    for cutout, placement in zip(cutouts, placements):
        pasted = _pasted(cutout, placement, size, pinhole_xy, reach, with_colour=False)
        if pasted is not None:
            union[pasted[0]] |= pasted[1]
    return union


def _frame_objects(object_cutouts: list[list[Cutout | None]], tracks: list[ObjectTrack], t: int) -> tuple[list[Cutout], list[Placement]]:
    """The cutouts present at frame ``t`` and their placements."""
    frames = len(object_cutouts[0])
    present = [(cutouts[t], track) for cutouts, track in zip(object_cutouts, tracks) if cutouts[t] is not None]
    return [c for c, _ in present], [track.placement(c, t, frames) for c, track in present]


def _track(scale: float, extent: tuple[int, int, int, int], draw: np.ndarray, size: tuple[int, int], drift_px: float) -> ObjectTrack:
    """An object's track keeping its whole run (``extent``: x0, y0, x1, y1 in source pixels) inside
    the frame but for ``_OUTSIDE`` of it. draw: [3] uniform numbers (x position, y position, drift direction)."""
    height, width = size
    direction = (math.cos(2 * math.pi * draw[2]), math.sin(2 * math.pi * draw[2]))
    start, end = [], []
    for axis, limit in enumerate((width, height)):
        slack = _OUTSIDE * scale * (extent[axis + 2] - extent[axis])
        low, high = -scale * extent[axis] - slack, limit - scale * extent[axis + 2] + slack
        span = high - low
        if span <= 0:  # the run is much larger than the frame: centre it
            start.append((low + high) / 2)
            end.append((low + high) / 2)
            continue
        step = float(np.clip(drift_px * direction[axis], -span, span))
        first = low + max(-step, 0.0) + draw[axis] * (span - abs(step))
        start.append(first)
        end.append(first + step)
    return ObjectTrack(scale, (start[0], start[1]), (end[0], end[1]))


def _least_overlapping(object_cutouts: list[list[Cutout | None]], candidates: np.ndarray, scales: np.ndarray,
                       extents: list[tuple[int, int, int, int]], size: tuple[int, int], drift_px: float,
                       pinhole_xy: np.ndarray | None) -> list[np.ndarray]:
    """Per object the candidate draw ([C, 3] of candidates[i]: [objects, C, 3]) whose masks on a few
    probe frames overlap the objects already placed least (the first one on ties)."""
    frames = len(object_cutouts[0])
    probes = np.unique(np.linspace(0, frames - 1, min(frames, _OVERLAP_PROBES)).round().astype(int))
    taken = np.zeros((probes.size, *size), bool)
    chosen = []
    for cutouts, options, scale, extent in zip(object_cutouts, candidates, scales, extents):
        best = None
        for draw in options:
            track = _track(float(scale), extent, draw, size, drift_px)
            masks = np.stack([union_mask(size, *_frame_objects([cutouts], [track], int(t)), pinhole_xy) for t in probes])
            overlap = int((masks & taken).sum())
            if best is None or overlap < best[0]:
                best = (overlap, draw, masks)
            if overlap == 0:
                break
        chosen.append(best[1])
        taken |= best[2]
    return chosen


def plan_tracks(object_cutouts: list[list[Cutout | None]], size: tuple[int, int], config: CompositeConfig,
                pinhole_xy: np.ndarray | None = None) -> list[ObjectTrack]:
    """Scales and drifts of the objects, from ``config.seed``.

    object_cutouts[i][t]: object i at target frame t (None where its mask is empty), every list as
    long as the sequence; size: ``(H, W)``; pinhole_xy: [H, W, 2] float32 or None. Each object
    takes, of ``_CANDIDATES`` seeded positions and drift directions, the one where it overlaps the
    objects before it least (a crowd should not merge into one blob); the common scale is then
    calibrated so that the mean union coverage is close to ``config.coverage``.
    """
    frames = len(object_cutouts[0])
    assert len(object_cutouts) == config.objects and all(len(c) == frames for c in object_cutouts), \
        f"{config.objects} objects with one entry per frame expected, got {[len(c) for c in object_cutouts]}"
    height, width = size
    rng = np.random.default_rng([config.seed, _PLACEMENT_STREAM])
    candidates = rng.random((config.objects, _CANDIDATES, 3))
    extents, areas = [], []
    for i, cutouts in enumerate(object_cutouts):
        present = [c for c in cutouts if c is not None]
        assert present, f"object {i} is absent from every frame"
        extents.append((min(c.corner[0] for c in present), min(c.corner[1] for c in present),
                        max(c.corner[0] + c.mask.shape[1] for c in present), max(c.corner[1] + c.mask.shape[0] for c in present)))
        areas.append(np.mean([c.mask.sum() for c in present]))
    relative = np.array(config.object_scale or (1.0,) * config.objects)
    base = relative * math.sqrt(config.coverage * height * width / float(np.dot(np.square(relative), areas)))
    drift_px = config.drift * width
    draws = _least_overlapping(object_cutouts, candidates, base, extents, size, drift_px, pinhole_xy)
    sample = np.unique(np.linspace(0, frames - 1, min(frames, _CALIBRATION_FRAMES)).round().astype(int))
    gain = 1.0
    for _ in range(_CALIBRATION_STEPS):
        tracks = [_track(float(b * gain), e, d, size, drift_px) for b, e, d in zip(base, extents, draws)]
        achieved = np.mean([union_mask(size, *_frame_objects(object_cutouts, tracks, t), pinhole_xy).mean() for t in sample])
        if abs(achieved - config.coverage) <= _COVERAGE_TOLERANCE * config.coverage:
            break
        gain *= math.sqrt(config.coverage / max(achieved, 1e-4))  # coverage grows with the square of the scale
    return tracks


# --- the writer: reads the inputs, writes the folder ---------------------------------------------

def read_stamp(folder: Path) -> dict | None:
    """The ``composite.json`` of a composite folder, or None when there is none (or it is unreadable)."""
    try:
        return json.loads((Path(folder) / STAMP_FILE).read_text())
    except (OSError, ValueError):
        return None


def write_composite_sequence(out_dir: Path, background_dir: Path, davis_root: Path, config: CompositeConfig) -> Path:
    """Composite DAVIS objects onto the TUM-layout sequence ``background_dir`` into ``out_dir``
    (replacing an older composite there) and return ``out_dir``.

    Raises ``InputDataError`` when ``out_dir`` holds something other than a composite, or an input
    is missing or unreadable.
    """
    out_dir, background_dir, davis_root = Path(out_dir), Path(background_dir), Path(davis_root)
    _check_replaceable(out_dir)
    entries, camera = _read_background(background_dir)
    first = read_color_image(background_dir / entries[0].filename, frame=0)
    size = first.shape[:2]
    if camera.size is not None and camera.size != size:
        raise InputDataError(f"{background_dir / entries[0].filename}: image is {size[1]}x{size[0]} but "
                             f"{background_dir / CAMERA_FILE_NAME} is for {camera.width}x{camera.height}; fix the camera file")
    frames = len(entries)
    davis_frames, object_cutouts = _load_objects(davis_root, config, frames)
    pinhole_xy = pinhole_coordinates(camera.intrinsics(), np.array(camera.distortion, np.float64), size) if camera.has_distortion else None
    tracks = plan_tracks(object_cutouts, size, config, pinhole_xy)

    def fill(partial: Path) -> dict:
        coverage = _write_frames(partial, background_dir, entries, size, object_cutouts, tracks, pinhole_xy, config.feather)
        for name in ("groundtruth.txt", CAMERA_FILE_NAME):
            if (background_dir / name).is_file():
                shutil.copyfile(background_dir / name, partial / name)
        return _stamp(config, str(background_dir), davis_root, davis_frames, tracks, coverage)

    return _write_atomically(out_dir, fill)


def write_davis_composite(out_dir: Path, davis_root: Path, background: str, config: CompositeConfig,
                          jpeg_quality: int = 95) -> Path:
    """Composite DAVIS objects (``config``) onto the DAVIS sequence ``background`` of ``davis_root``
    into ``out_dir``, a DAVIS root with the one sequence ``out_dir.name`` (replacing an older
    composite there), and return ``out_dir``. The composite has the background's length; its masks
    are the background's annotation united with the pasted objects'. DAVIS frames are undistorted
    (pinhole), so objects are pasted without a lens model.

    Raises ``InputDataError`` when ``out_dir`` holds something other than a composite, or an input
    is missing or unreadable.
    """
    out_dir, davis_root = Path(out_dir), Path(davis_root)
    _check_replaceable(out_dir)
    if background not in davis_sequences(davis_root):
        raise InputDataError(f"DAVIS background sequence '{background}' is not under {davis_root / 'JPEGImages' / DAVIS_QUALITY}; "
                             f"choose one of: {', '.join(davis_sequences(davis_root)) or '(none: give the DAVIS root)'}")
    pairs = list_davis_sequence(davis_root, background)
    if not pairs:
        raise InputDataError(f"DAVIS sequence folder {davis_root / 'JPEGImages' / DAVIS_QUALITY / background} holds no frames; "
                             "choose another background")
    size = read_color_image(pairs[0][0], frame=0).shape[:2]
    davis_frames, object_cutouts = _load_objects(davis_root, config, len(pairs))
    tracks = plan_tracks(object_cutouts, size, config)

    def fill(partial: Path) -> dict:
        name = out_dir.name
        frame_dir, mask_dir = partial / "JPEGImages" / DAVIS_QUALITY / name, partial / "Annotations" / DAVIS_QUALITY / name
        frame_dir.mkdir(parents=True)
        mask_dir.mkdir(parents=True)
        coverage = []
        for t, (image_path, mask_path) in enumerate(pairs):
            image = read_color_image(image_path, frame=t)
            if image.shape[:2] != size:
                raise InputDataError(f"{image_path}: image is {image.shape[1]}x{image.shape[0]}, but the first frame is "
                                     f"{size[1]}x{size[0]}; all background frames must share one size", frame=t)
            own = read_mask_png(mask_path, frame=t)
            frame, pasted = paste_objects(image, *_frame_objects(object_cutouts, tracks, t), None, config.feather)
            mask = own | pasted
            _write_image(frame_dir / f"{t:05d}.jpg", np.ascontiguousarray(frame[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
            _write_image(mask_dir / f"{t:05d}.png", np.where(mask, 255, 0).astype(np.uint8))
            coverage.append(float(pasted.mean()))
        return _stamp(config, f"davis:{background}", davis_root, davis_frames, tracks, coverage)

    return _write_atomically(out_dir, fill)


def _check_replaceable(out_dir: Path) -> None:
    """A writer replaces only an older composite (or an empty folder): anything else is the user's."""
    if out_dir.exists() and not (out_dir.is_dir() and (read_stamp(out_dir) is not None or not any(out_dir.iterdir()))):
        raise InputDataError(f"{out_dir} exists and is not a composite sequence folder (no {STAMP_FILE}); "
                             "remove it or choose another output folder")


def _stamp(config: CompositeConfig, background: str, davis_root: Path, davis_frames: list[list[int]],
           tracks: list[ObjectTrack], coverage: list[float]) -> dict:
    """The ``composite.json`` record; ``coverage``: the pasted objects' share of each frame."""
    return {
        "generator": "ggd_flow.io.composite", "generator_version": GENERATOR_VERSION,
        "config": json.loads(json.dumps(dataclasses.asdict(config))),
        "background": background, "davis_root": str(davis_root), "frames": len(coverage),
        "objects": [{"sequence": seq, "davis_frames": _runs(used), "scale": round(track.scale, 6),
                     "drift_px": [round(track.end[0] - track.start[0], 3), round(track.end[1] - track.start[1], 3)]}
                    for seq, used, track in zip(config.object_sequences(), davis_frames, tracks)],
        "mean_coverage": round(float(np.mean(coverage)), 6),
        "coverage_range": [round(float(np.min(coverage)), 6), round(float(np.max(coverage)), 6)],
    }


def _write_atomically(out_dir: Path, fill) -> Path:
    """Build the folder in a hidden sibling (``fill(partial) -> stamp``), write the stamp last and swap
    it into place: an interrupted run leaves no folder a later run would take for a composite."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    partial = out_dir.with_name(f".{out_dir.name}.partial-{os.getpid()}")
    shutil.rmtree(partial, ignore_errors=True)
    try:
        stamp = fill(partial)
        (partial / STAMP_FILE).write_text(json.dumps(stamp, indent=2) + "\n")
        swap_into_place(partial, out_dir)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return out_dir


def _runs(indices: list[int]) -> list[list[int]]:
    """Frame numbers as inclusive ``[first, last]`` runs of consecutive frames (forward or backward),
    so the stamp stays small for long backgrounds."""
    runs = [[indices[0], indices[0]]]
    for index in indices[1:]:
        run = runs[-1]
        step = run[1] - run[0]
        if abs(index - run[1]) == 1 and (step == 0 or index - run[1] == (1 if step > 0 else -1)):
            run[1] = index
        else:
            runs.append([index, index])
    return runs


def _read_background(folder: Path) -> tuple[list, CameraModel]:
    """The background's rgb list entries and camera (its ``camera.yaml`` is needed: it is copied)."""
    if not folder.is_dir():
        raise InputDataError(f"background folder {folder} does not exist or is not a folder; give a TUM-layout sequence folder")
    if not (folder / CAMERA_FILE_NAME).is_file():
        raise InputDataError(f"background folder {folder} has no {CAMERA_FILE_NAME}; write one (see docs/ingest.md): "
                             "objects are pasted through its lens model and it is copied into the composite")
    entries = parse_list_file(folder / "rgb.txt")
    if not entries:
        raise InputDataError(f"{folder / 'rgb.txt'} lists no frames; the background needs at least one")
    stems = [Path(e.filename).stem for e in entries]
    if len(set(stems)) != len(stems):
        raise InputDataError(f"{folder / 'rgb.txt'} lists two images with the same name in different folders; "
                             "the composite names its frames by file name, so make them unique")
    return entries, load_camera_file(folder / CAMERA_FILE_NAME)


def _load_objects(davis_root: Path, config: CompositeConfig, frames: int) -> tuple[list[list[int]], list[list[Cutout | None]]]:
    """Per object the DAVIS frames used and the cutouts for every target frame (one cached cutout
    per DAVIS frame, so memory stays bounded for long backgrounds)."""
    rng = np.random.default_rng([config.seed, _START_STREAM])
    available = davis_sequences(davis_root)
    for seq in config.sequences:
        if seq not in available:
            hint = f"available: {', '.join(available)}" if available else f"{davis_root} has no JPEGImages/{DAVIS_QUALITY}: give the DAVIS root"
            raise InputDataError(f"DAVIS sequence '{seq}' is not under {davis_root / 'JPEGImages' / DAVIS_QUALITY}; choose other sequences ({hint})")
    pairs = {seq: list_davis_sequence(davis_root, seq) for seq in dict.fromkeys(config.object_sequences())}
    cache: dict[tuple[str, int], Cutout | None] = {}

    def cutout(seq: str, index: int) -> Cutout | None:
        if (seq, index) not in cache:
            image, mask = pairs[seq][index]
            cache[seq, index] = cut_out(read_color_image(image), read_mask_png(mask))
        return cache[seq, index]

    used, object_cutouts = [], []
    for i, seq in enumerate(config.object_sequences()):
        length = len(pairs[seq])
        if length == 0:
            raise InputDataError(f"DAVIS sequence folder {davis_root / 'JPEGImages' / DAVIS_QUALITY / seq} holds no frames; choose another sequence")
        if config.start_frames:
            start = config.start_frames[i]
            if start >= length:
                raise InputDataError(f"start frame {start} of object {i} is beyond DAVIS sequence '{seq}' "
                                     f"({length} frames in {pairs[seq][0][0].parent}); give a frame below {length}")
        else:
            quality = np.array([(is_spoiled(m), m.sum()) for m in (read_mask_png(p) for _, p in pairs[seq])])  # [L, 2]
            start = choose_start(quality[:, 0].astype(bool), quality[:, 1], frames, rng)
        indices = [davis_frame(start, t, length) for t in range(frames)]
        cutouts = [cutout(seq, k) for k in indices]
        if all(c is None for c in cutouts):
            raise InputDataError(f"the DAVIS annotations of '{seq}' ({pairs[seq][0][1].parent}) are empty in frames "
                                 f"{indices[0]}..{indices[-1]}; choose another sequence or start frame")
        used.append(indices)
        object_cutouts.append(cutouts)
    return used, object_cutouts


def _write_frames(folder: Path, background_dir: Path, entries: list, size: tuple[int, int], object_cutouts: list[list[Cutout | None]],
                  tracks: list[ObjectTrack], pinhole_xy: np.ndarray | None, feather: float) -> list[float]:
    """Composite and write every frame and its mask, and ``rgb.txt``; returns each frame's coverage."""
    for sub in ("rgb", MASKS_FOLDER):
        (folder / sub).mkdir(parents=True)
    coverage, lines = [], []
    for t, entry in enumerate(entries):
        background = read_color_image(background_dir / entry.filename, frame=t)
        if background.shape[:2] != size:
            raise InputDataError(f"{background_dir / entry.filename}: image is {background.shape[1]}x{background.shape[0]}, but the "
                                 f"first frame is {size[1]}x{size[0]}; all background frames must share one size", frame=t)
        frame, mask = paste_objects(background, *_frame_objects(object_cutouts, tracks, t), pinhole_xy, feather)
        name = f"{Path(entry.filename).stem}.png"
        _write_image(folder / "rgb" / name, np.ascontiguousarray(frame[:, :, ::-1]))
        _write_image(folder / MASKS_FOLDER / name, np.where(mask, 255, 0).astype(np.uint8))
        coverage.append(float(mask.mean()))
        lines.append(f"{entry.timestamp:.6f} rgb/{name}\n")
    (folder / "rgb.txt").write_text(f"# color images\n# file: composite of '{background_dir.name}' (ggd_flow.io.composite)\n"
                                    "# timestamp filename\n" + "".join(lines))
    return coverage


def _write_image(path: Path, image: np.ndarray, options: list[int] | None = None) -> None:
    if not cv2.imwrite(str(path), image, options or []):
        raise InputDataError(f"could not write {path}; check that the disk is writable and not full")
