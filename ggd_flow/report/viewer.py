"""Data and code of the report's interactive 3D view (three.js, vendored under ``vendor/three``).

Browsers refuse ES modules from ``file://`` pages, and three.js r187 ships only ES modules, so the
page carries the library inline: an import map names ``three`` and ``three/core`` as ``data:``
URLs (the one relative import of ``three.module.js`` is pointed at ``three/core``). Each sequence's
scene is a small classic script beside the page (classic scripts do load from ``file://``) that
the viewer fetches when the sequence is picked, so a catalog of many sequences keeps a light page.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np

VENDOR = Path(__file__).resolve().parent / "vendor" / "three"
THREE_CORE = VENDOR / "three.core.js"
THREE_MODULE = VENDOR / "three.module.js"
THREE_LICENSE = VENDOR / "LICENSE"
THREE_VERSION = "0.187.0"
VIEWER_SCRIPT = Path(__file__).resolve().parent / "viewer.js"
CORE_IMPORT = "from './three.core.js'"
"""How three.module.js imports the core; each occurrence becomes ``from 'three/core'``."""
CAMERA_FRAME_UP = (0.0, -1.0, 0.0)
"""Up of the tracker's own frame (the first camera's: y points down)."""
WORLD_UP = (0.0, 0.0, 1.0)
"""Up of the ground-truth worlds of TUM, Bonn and the toy scenes."""


def sample_indices(count: int, limit: int, seed: int = 0) -> np.ndarray:  # -> [min(count, limit)] int64, sorted
    """A seeded random subset of ``range(count)`` of at most ``limit`` indices (all when count <= limit)."""
    if limit < 0:
        raise ValueError(f"limit must be >= 0, got {limit}")
    if count <= limit:
        return np.arange(count, dtype=np.int64)
    return np.sort(np.random.default_rng(seed).choice(count, size=limit, replace=False)).astype(np.int64)


def _encode(array: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(array, dtype=np.dtype(dtype).newbyteorder("<")).tobytes()).decode("ascii")


def scene_payload(
    name: str,
    estimate: np.ndarray,  # [N, 3] estimated camera centres (in the reference's frame when there is one)
    reference: np.ndarray | None = None,  # [M, 3] ground-truth camera centres
    points: np.ndarray | None = None,  # [G, 3] map Gaussian centres, already subsampled
    colours: np.ndarray | None = None,  # [G, 3] float RGB in [0, 1] (clipped)
) -> dict:
    """What the viewer draws for one sequence: base64 little-endian float32 positions and uint8
    colours, the point to orbit around and a radius that frames the trajectories and most of the map."""
    estimate = np.asarray(estimate, np.float64)
    assert estimate.ndim == 2 and estimate.shape[1] == 3 and len(estimate), f"estimate is [N, 3], got {estimate.shape}"
    parts = [estimate]
    payload = {"name": name, "estimate": _encode(estimate, "f4"), "up": list(WORLD_UP if reference is not None else CAMERA_FRAME_UP)}
    if reference is not None:
        reference = np.asarray(reference, np.float64)
        assert reference.ndim == 2 and reference.shape[1] == 3, f"reference is [M, 3], got {reference.shape}"
        payload["reference"] = _encode(reference, "f4")
        parts.append(reference)
    if points is not None and len(points):
        points = np.asarray(points, np.float64)
        colours = np.asarray(colours, np.float64)
        assert points.ndim == 2 and points.shape[1] == 3, f"points are [G, 3], got {points.shape}"
        assert colours.shape == points.shape, f"colours {colours.shape} must match points {points.shape}"
        payload["points"] = _encode(points, "f4")
        payload["colours"] = _encode(np.rint(np.clip(colours, 0.0, 1.0) * 255), "u1")
        # Framing ignores the outer tenth of the map: stray Gaussians would shrink the view.
        parts.append(np.percentile(points, [5, 95], axis=0))
    everything = np.concatenate(parts)
    low, high = everything.min(axis=0), everything.max(axis=0)
    payload["centre"] = ((low + high) / 2).tolist()
    payload["radius"] = float(max(np.linalg.norm(high - low) / 2, 1e-3))
    payload["counts"] = {"estimate": len(estimate), "reference": 0 if reference is None else len(reference),
                         "points": 0 if points is None else len(points)}
    return payload


def scene_script(payload: dict) -> str:
    """A classic script registering ``payload`` under ``window.ggdScenes[name]``."""
    return f"(window.ggdScenes = window.ggdScenes || {{}})[{json.dumps(payload['name'])}] = {json.dumps(payload)};\n"


def _data_url(source: str) -> str:
    return "data:text/javascript;base64," + base64.b64encode(source.encode("utf-8")).decode("ascii")


def three_import_map() -> str:
    """The JSON of an import map serving three.js r187 from ``data:`` URLs."""
    module = THREE_MODULE.read_text(encoding="utf-8")
    occurrences = module.count(CORE_IMPORT)
    if occurrences != 2:
        raise RuntimeError(f"{THREE_MODULE} imports its core {occurrences} times as {CORE_IMPORT!r}, expected 2 "
                           "(its import and its re-export): was three.js upgraded? See vendor/three/README.md")
    module = module.replace(CORE_IMPORT, "from 'three/core'")
    return json.dumps({"imports": {"three": _data_url(module), "three/core": _data_url(THREE_CORE.read_text(encoding="utf-8"))}})


def viewer_module() -> str:
    """The viewer's own ES module (drawing, orbiting, loading scenes)."""
    return VIEWER_SCRIPT.read_text(encoding="utf-8")


def three_licence() -> str:
    return THREE_LICENSE.read_text(encoding="utf-8")
