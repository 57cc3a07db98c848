"""Human-readable descriptions of artifacts, and frames dumped as PNG, for ``ggd-flow show``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ggd_flow.engine.datasets import Dataset, ParquetDataset, ZarrDataset
from ggd_flow.errors import GGDError


def _zarr_array(dataset: ZarrDataset, array_name: str | None):
    node = dataset.load()
    if hasattr(node, "shape"):
        if array_name:
            raise GGDError(f"{dataset.filepath} is a single array; drop '/{array_name}'")
        return node
    names = sorted(name for name, _ in node.arrays())
    if array_name is None:
        if len(names) != 1:
            raise GGDError(f"{dataset.filepath} holds arrays {names}; name one, e.g. DATASET/{names[0]}")
        array_name = names[0]
    if array_name not in names:
        raise GGDError(f"{dataset.filepath} has no array '{array_name}'; it holds {names}")
    return node[array_name]


def array_statistics(array, max_frames: int = 64) -> dict:
    """min/max/mean/std and non-zero fraction over up to ``max_frames`` evenly spaced frames."""
    count = array.shape[0] if array.ndim else 1
    picks = np.unique(np.linspace(0, count - 1, num=min(count, max_frames)).astype(int)) if array.ndim else [None]
    total, total_sq, nonzero, elements = 0.0, 0.0, 0, 0
    low, high = np.inf, -np.inf
    for index in picks:
        block = np.asarray(array[index] if index is not None else array[...], dtype=np.float64)
        total += block.sum()
        total_sq += np.square(block).sum()
        nonzero += int(np.count_nonzero(block))
        elements += block.size
        low, high = min(low, block.min(initial=np.inf)), max(high, block.max(initial=-np.inf))
    mean = total / max(elements, 1)
    return {
        "frames_sampled": len(picks),
        "min": float(low),
        "max": float(high),
        "mean": float(mean),
        "std": float(np.sqrt(max(total_sq / max(elements, 1) - mean * mean, 0.0))),
        "nonzero_fraction": nonzero / max(elements, 1),
    }


def describe_dataset(dataset: Dataset, array_name: str | None = None, head: int = 5) -> str:
    info = dataset.describe()
    lines = [f"{info['type']}: {info['filepath']}"]
    if isinstance(dataset, ZarrDataset):
        lines.append("attributes: " + json.dumps(info.get("attributes", {}), default=str))
        for name, meta in info["arrays"].items():
            if array_name and name != array_name:
                continue
            lines.append(f"array {name}: shape {tuple(meta['shape'])} dtype {meta['dtype']} chunks {tuple(meta['chunks'])} codecs {meta['codecs']}")
            if meta["attributes"]:
                lines.append("  attributes: " + json.dumps(meta["attributes"], default=str))
            stats = array_statistics(_zarr_array(dataset, None if name == "/" else name))
            lines.append("  values: " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in stats.items()))
    elif isinstance(dataset, ParquetDataset):
        lines.append(f"rows: {info['rows']}")
        lines.append(info["schema"])
        lines.append(dataset.load().head(head).to_string())
    else:
        lines += [f"{k}: {v}" for k, v in info.items() if k not in ("type", "filepath")]
    return "\n".join(lines)


SMALL_SIDE_PX = 100
"""Arrays whose long side is below this (patch grids) are enlarged for viewing..."""
VIEW_SIDE_PX = 256
"""... by the whole factor that makes their long side at least this, nearest-neighbour (one block per patch)."""


def frame_to_image(frame: np.ndarray, units: str = "") -> tuple[np.ndarray, str]:
    """One frame of any artifact as an 8-bit image, and what its pixels mean: RGB as is, booleans
    black/white, 2 channels (flow, cue) as their magnitude from 0, other scalars min-max scaled,
    more channels (features) as their first 3 principal components. ``units`` (the array's
    ``units`` attribute) goes into the description."""
    frame = np.asarray(frame)
    unit = f" {units}" if units else ""
    if frame.dtype == np.uint8 and frame.ndim in (2, 3) and (frame.ndim == 2 or frame.shape[-1] == 3):
        return frame, "RGB as stored" if frame.ndim == 3 else "grey levels as stored"
    if frame.dtype == bool:
        return frame.astype(np.uint8) * 255, "white = True, black = False"
    values = frame.astype(np.float64)
    if values.ndim == 3 and values.shape[-1] > 3:
        flat = values.reshape(-1, values.shape[-1])
        flat = flat - flat.mean(axis=0)
        _, _, components = np.linalg.svd(flat, full_matrices=False)
        values = (flat @ components[:3].T).reshape(values.shape[:2] + (3,))
        low, high = np.nanmin(values), np.nanmax(values)
        meaning = f"the first 3 principal components of the {frame.shape[-1]} channels as R, G, B (min-max scaled)"
    elif values.ndim == 3 and values.shape[-1] == 2:
        values = np.linalg.norm(values, axis=-1)
        low, high = 0.0, np.nanmax(values)
        meaning = f"magnitude of the 2 components (e.g. dx, dy): black = 0, white = {high:.4g}{unit}, linear"
    else:
        low, high = np.nanmin(values), np.nanmax(values)
        meaning = f"black = {low:.4g}{unit}, white = {high:.4g}{unit}, linear"
    scaled = (values - low) / (high - low) if high > low else np.zeros_like(values)
    return np.clip(scaled * 255.0 + 0.5, 0, 255).astype(np.uint8), meaning


def enlarge_small(image: np.ndarray) -> tuple[np.ndarray, int]:
    """``image`` ``[H, W(, C)]`` repeated ``k`` times along both axes when it is small (see :data:`SMALL_SIDE_PX`), and ``k``."""
    long_side = max(image.shape[:2])
    if image.ndim < 2 or long_side >= SMALL_SIDE_PX:
        return image, 1
    factor = -(-VIEW_SIDE_PX // long_side)
    return image.repeat(factor, axis=0).repeat(factor, axis=1), factor


def overlay_mask(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``rgb`` ``[H, W, 3]`` uint8 with the pixels of ``mask`` ``[H, W]`` bool tinted half red."""
    assert rgb.shape[:2] == mask.shape and rgb.ndim == 3, (rgb.shape, mask.shape)
    out = rgb.astype(np.float64)
    out[mask] = 0.5 * out[mask] + 0.5 * np.array([255.0, 0.0, 0.0])
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def side_by_side(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Two images of one height next to each other (grey ones as RGB), ``[H, W1 + W2, 3]`` uint8."""
    colour = [image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2) for image in (left, right)]
    assert colour[0].shape[0] == colour[1].shape[0], (left.shape, right.shape)
    return np.concatenate(colour, axis=1)


def frame_picture(dataset: Dataset, array_name: str | None, frame: int) -> tuple[np.ndarray, str]:
    """Frame ``frame`` of a zarr artifact (its array ``array_name``) as an 8-bit image, enlarged when it is a
    small patch grid, and a sentence saying what the image shows."""
    if not isinstance(dataset, ZarrDataset):
        raise GGDError(f"--png works on zarr datasets; {dataset.filepath} is {dataset.type_name}")
    array = _zarr_array(dataset, array_name)
    if not 0 <= frame < array.shape[0]:
        raise GGDError(f"--frame {frame} is out of range: {dataset.filepath} has {array.shape[0]} frames (0..{array.shape[0] - 1})")
    image, meaning = frame_to_image(array[frame], str(array.attrs.get("units", "")))
    image, factor = enlarge_small(image)
    enlarged = f"; enlarged {factor}x, nearest neighbour (one block per cell)" if factor > 1 else ""
    return image, f"frame {frame} of {dataset.filepath}{'/' + array_name if array_name else ''}: {meaning}{enlarged}"


def write_png(image: np.ndarray, out: Path) -> Path:
    """Write an RGB or grey uint8 image as PNG."""
    import cv2

    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), image[..., ::-1] if image.ndim == 3 else image):
        raise GGDError(f"could not write {out}; check the folder exists and the name ends in .png")
    return out
