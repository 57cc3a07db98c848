"""The map as a 3D Gaussian Splatting PLY, in the layout of the original implementation (Kerbl et al.
2023, ``GaussianModel.save_ply``), written and read with numpy only, so common splat viewers open it.

Layout: ``binary_little_endian 1.0``, one ``vertex`` element, every property ``float`` (float32), in
this order::

    x y z                 mean (metres, world frame)
    nx ny nz              normals, always 0 (the original writes zeros too)
    f_dc_0 f_dc_1 f_dc_2  SH degree-0 coefficient per RGB channel: (c − 0.5) / C0, C0 = 0.28209479177387814
    f_rest_0 .. f_rest_44 higher SH coefficients (degree 3 layout), all 0: the map has view-independent colour
    opacity               logit(o) = log(o / (1 − o))
    scale_0 .. scale_2    log of the per-axis standard deviations (metres)
    rot_0 .. rot_3        unit quaternion (w, x, y, z), rotation of the Gaussian's axes into the world

A viewer computes colour = 0.5 + C0·f_dc, opacity = sigmoid(opacity), scale = exp(scale) and
normalises rot, which is what :func:`read_gaussian_ply` does.

Writing is crash-safe: the file is written to a temporary sibling (``.{name}.tmp-{pid}``), flushed
to disk and renamed over ``path``, so ``path`` holds either the old file or the complete new one.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ggd_flow.errors import InputDataError

SH_C0 = 0.28209479177387814
"""Degree-0 real spherical harmonic, 1 / (2 sqrt(pi)): colour = 0.5 + SH_C0 · f_dc."""
SH_REST = 45
"""f_rest_* coefficients in the standard layout: 3 channels x 15 for SH degree 3."""
PLY_PROPERTIES: tuple[str, ...] = (
    ("x", "y", "z", "nx", "ny", "nz")
    + tuple(f"f_dc_{i}" for i in range(3))
    + tuple(f"f_rest_{i}" for i in range(SH_REST))
    + ("opacity",)
    + tuple(f"scale_{i}" for i in range(3))
    + tuple(f"rot_{i}" for i in range(4))
)
"""Vertex properties in file order, all float32."""
MAX_HEADER_BYTES = 1 << 16


def gaussian_ply_header(count: int) -> bytes:
    """The ASCII header of a standard-layout file with ``count`` Gaussians, ``\\n`` line endings."""
    lines = ["ply", "format binary_little_endian 1.0", f"element vertex {count}"]
    lines += [f"property float {name}" for name in PLY_PROPERTIES]
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii")


def _as_array(name: str, value, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape`` (None: any length, the same for all)."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__} ({err})") from None
    if array.ndim != len(shape) or any(want is not None and got != want for got, want in zip(array.shape, shape)):
        spec = "[" + ", ".join("N" if s is None else str(s) for s in shape) + "]"
        raise ValueError(f"{name} must be {spec}, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} has NaN or infinite values")
    return array


def write_gaussian_ply(
    path: str | os.PathLike,
    means: np.ndarray,  # [N, 3] metres, world frame
    colors_rgb: np.ndarray,  # [N, 3] in [0, 1]
    opacities: np.ndarray,  # [N] in (0, 1), open interval (stored as a logit)
    scales: np.ndarray,  # [N, 3] metres, > 0 (stored as logs)
    quats: np.ndarray,  # [N, 4] (w, x, y, z), any non-zero norm (stored normalised)
) -> None:
    """Write Gaussians as a standard-layout 3D Gaussian Splatting PLY (see the module docstring).

    Takes numpy arrays (or anything ``np.asarray`` converts; for torch tensors pass
    ``t.detach().cpu().numpy()``). Refuses with ValueError: wrong shapes, different N, NaN or
    infinite values, colours outside [0, 1], opacities outside (0, 1), scales <= 0, quaternions of
    zero norm. N = 0 writes a valid file with no vertices. Parent folders are created.
    """
    means = _as_array("means", means, (None, 3))
    count = means.shape[0]
    colors_rgb = _as_array("colors_rgb", colors_rgb, (count, 3))
    opacities = _as_array("opacities", opacities, (count,))
    scales = _as_array("scales", scales, (count, 3))
    quats = _as_array("quats", quats, (count, 4))
    if np.any(colors_rgb < 0) or np.any(colors_rgb > 1):
        raise ValueError("colors_rgb must lie in [0, 1] (clip them first)")
    if np.any(opacities <= 0) or np.any(opacities >= 1):
        raise ValueError("opacities must lie in the open interval (0, 1): the file stores their logit")
    if np.any(scales <= 0):
        raise ValueError("scales must be > 0 metres: the file stores their log")
    norms = np.linalg.norm(quats, axis=1, keepdims=True)
    if np.any(norms < 1e-12):
        raise ValueError("quats must have a non-zero norm")

    table = np.zeros((count, len(PLY_PROPERTIES)), dtype="<f4")
    table[:, 0:3] = means
    table[:, 6:9] = (colors_rgb - 0.5) / SH_C0
    start = 9 + SH_REST
    table[:, start] = np.log(opacities) - np.log1p(-opacities)
    table[:, start + 1:start + 4] = np.log(scales)
    table[:, start + 4:start + 8] = quats / norms

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(temporary, "wb") as handle:
            handle.write(gaussian_ply_header(count))
            handle.write(np.ascontiguousarray(table).tobytes())
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def _read_header(handle, path: Path) -> tuple[int, list[str]]:
    """Parse the header: (vertex count, property names in order); InputDataError when not supported."""
    def refuse(what: str) -> InputDataError:
        return InputDataError(f"{path}: {what}; expected a binary little-endian 3D Gaussian Splatting PLY (float vertex properties)")

    lines: list[str] = []
    read = 0
    while True:
        raw = handle.readline(MAX_HEADER_BYTES)
        read += len(raw)
        if not raw or read > MAX_HEADER_BYTES:
            raise refuse("no end_header within the first 64 KiB")
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise refuse("the header is not ASCII") from None
        if line == "end_header":
            break
        lines.append(line)
    if not lines or lines[0] != "ply":
        raise refuse("not a PLY file (first line is not 'ply')")
    count, names, element = None, [], None
    for line in lines[1:]:
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        if parts[0] == "format":
            if parts[1:] != ["binary_little_endian", "1.0"]:
                raise refuse(f"format '{' '.join(parts[1:])}' is not supported")
        elif parts[0] == "element":
            if len(parts) != 3 or parts[1] != "vertex" or element is not None:
                raise refuse(f"element line '{line}' is not supported (one 'element vertex N' only)")
            element = parts[1]
            try:
                count = int(parts[2])
            except ValueError:
                raise refuse(f"bad vertex count in '{line}'") from None
            if count < 0:
                raise refuse(f"negative vertex count in '{line}'")
        elif parts[0] == "property":
            if element is None:
                raise refuse("a property before the vertex element")
            if len(parts) != 3 or parts[1] not in ("float", "float32"):
                raise refuse(f"property line '{line}' is not a float property")
            names.append(parts[2])
        else:
            raise refuse(f"unknown header line '{line}'")
    if count is None:
        raise refuse("no 'element vertex N' line")
    if len(set(names)) != len(names):
        raise refuse("duplicate property names")
    return count, names


def read_gaussian_ply(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a 3D Gaussian Splatting PLY -> decoded float32 arrays.

    ``{"means": [N, 3], "colors_rgb": [N, 3], "opacities": [N], "scales": [N, 3], "quats": [N, 4]}``:
    colours ``0.5 + C0·f_dc`` (not clipped, so files from other writers may give values outside
    [0, 1]), opacities ``sigmoid``, scales ``exp``, quaternions (w, x, y, z) normalised. The
    properties may come in any order and extra ones (f_rest_*, normals, ...) are ignored; missing
    standard ones, other formats or types, or a truncated file raise InputDataError.
    """
    path = Path(path)
    try:
        handle = open(path, "rb")
    except OSError as err:
        raise InputDataError(f"{path}: cannot open the PLY file ({err.strerror})") from None
    with handle:
        count, names = _read_header(handle, path)
        payload = handle.read()
    expected = count * len(names) * 4
    if len(payload) != expected:
        raise InputDataError(
            f"{path}: {len(payload)} bytes of vertex data, expected {expected} ({count} vertices x {len(names)} float32); "
            "the file is truncated or not a float-only PLY"
        )
    required = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"] + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)]
    missing = [name for name in required if name not in names]
    if missing:
        raise InputDataError(f"{path}: missing vertex properties {missing}; not a 3D Gaussian Splatting PLY")
    table = np.frombuffer(payload, dtype="<f4").reshape(count, len(names)).astype(np.float64)
    column = {name: i for i, name in enumerate(names)}

    def take(*wanted: str) -> np.ndarray:  # [N, len(wanted)] float64
        return table[:, [column[name] for name in wanted]]

    quats = take("rot_0", "rot_1", "rot_2", "rot_3")
    norms = np.linalg.norm(quats, axis=1, keepdims=True)
    quats = np.divide(quats, norms, out=np.zeros_like(quats), where=norms > 0)
    logits = take("opacity")[:, 0]
    return {
        "means": take("x", "y", "z").astype(np.float32),
        "colors_rgb": (0.5 + SH_C0 * take("f_dc_0", "f_dc_1", "f_dc_2")).astype(np.float32),
        "opacities": (0.5 * (1.0 + np.tanh(0.5 * logits))).astype(np.float32),  # sigmoid, overflow-free
        "scales": np.exp(take("scale_0", "scale_1", "scale_2")).astype(np.float32),
        "quats": quats.astype(np.float32),
    }
