"""Write a toy sequence to disk in the TUM RGB-D layout, atomically.

Layout of ``out_dir``::

    rgb/<timestamp>.png      8-bit RGB              rgb.txt          timestamp filename
    depth/<timestamp>.png    16-bit, 5000 per metre depth.txt        timestamp filename
    masks/<timestamp>.png    255 = moving object    groundtruth.txt  timestamp tx ty tz qx qy qz qw (camera-to-world)
    instances/<timestamp>.png  8-bit, mover index + 1 (0 = static scene), to tell paused from moving movers per pixel
    camera.yaml              fx fy cx cy, zero distortion
    movers.csv               per frame and mover: speed, whether it moves, visible pixels, pose
    toy.json                 the generator version and config (the stamp; written last)

The folder is written under a temporary sibling name and renamed into place at the end, so an
interrupted write never leaves a folder that looks complete.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
from pathlib import Path

import cv2
import numpy as np

from ggd_flow.errors import InputDataError
from ggd_flow.geometry import TUM_DEPTH_SCALE
from ggd_flow.io.poses import write_poses
from ggd_flow.toy import GENERATOR_VERSION, ToyConfig, generate, intrinsics

STAMP_FILE = "toy.json"
MOVERS_FILE = "movers.csv"
log = logging.getLogger(__name__)
RAW_FOLDER = "01_raw"
"""Folder of the data directory where the ingest stage writes generated toy sequences, one subfolder each."""
MAX_TUM_DEPTH_M = np.iinfo(np.uint16).max / TUM_DEPTH_SCALE
"""Deepest depth a TUM PNG can hold (13.1 m); deeper values are written as 0 (no measurement)."""


def toy_folder(data_dir: Path, seq: str) -> Path:
    """Where the ingest stage generates catalog sequence ``seq`` under ``data_dir``: a toy sequence (``movers.csv`` and
    the rest) or a DAVIS entry's pasted composite."""
    return data_dir / RAW_FOLDER / seq


def depth_to_tum_png(depth: np.ndarray) -> np.ndarray:
    """Metres ``[H, W]`` to TUM depth ``[H, W]`` uint16 (5000 per metre; 0 where unknown or too deep)."""
    assert depth.ndim == 2, f"depth is [H, W], got {depth.shape}"
    valid = np.isfinite(depth) & (depth > 0) & (depth <= MAX_TUM_DEPTH_M)
    return np.where(valid, np.rint(np.where(valid, depth, 0.0) * TUM_DEPTH_SCALE), 0).astype(np.uint16)


def stamp(config: ToyConfig) -> dict:
    """What ``toy.json`` holds for ``config``."""
    return {"generator": "ggd_flow.toy", "generator_version": GENERATOR_VERSION,
            "config": json.loads(json.dumps(dataclasses.asdict(config)))}


def read_stamp(folder: Path) -> dict | None:
    """The stamp of a toy folder, or None when there is none (or it is unreadable: regenerate)."""
    try:
        return json.loads((Path(folder) / STAMP_FILE).read_text())
    except (OSError, ValueError):
        return None


def is_current(folder: Path, config: ToyConfig) -> bool:
    """True when ``folder`` is a complete toy sequence made by this generator version from ``config``."""
    return read_stamp(folder) == stamp(config)


def ensure_toy_sequence(folder: Path, config: ToyConfig, workers: int = 1) -> Path:
    """``folder`` holding the toy sequence ``config``: generated there (on ``workers`` threads) unless its stamp
    already matches."""
    folder = Path(folder)
    if not is_current(folder, config):
        log.info("generating toy sequence into %s", folder)
        write_toy_sequence(folder, config, workers)
    return folder


def write_toy_sequence(out_dir: Path, config: ToyConfig, workers: int = 1) -> Path:
    """Generate ``config`` into ``out_dir`` (replacing an older toy sequence there; frames rendered on ``workers``
    threads, the same bytes) and return ``out_dir``.

    Raises ``InputDataError`` when ``out_dir`` exists and holds something other than a toy sequence.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not (out_dir.is_dir() and (read_stamp(out_dir) is not None or not any(out_dir.iterdir()))):
        raise InputDataError(f"{out_dir} exists and is not a toy sequence folder (no {STAMP_FILE}); "
                             "remove it or choose another output folder")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    partial = out_dir.with_name(f".{out_dir.name}.partial-{os.getpid()}")
    shutil.rmtree(partial, ignore_errors=True)
    try:
        _write_contents(partial, config, workers)
        swap_into_place(partial, out_dir)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return out_dir


def swap_into_place(partial: Path, out_dir: Path) -> None:
    """Rename the complete folder ``partial`` to ``out_dir``, retiring an older ``out_dir`` only after the swap."""
    if out_dir.exists():
        retired = out_dir.with_name(f".{out_dir.name}.old-{os.getpid()}")
        out_dir.rename(retired)
        partial.rename(out_dir)
        shutil.rmtree(retired)
    else:
        partial.rename(out_dir)


def _write_contents(folder: Path, config: ToyConfig, workers: int) -> None:
    for sub in ("rgb", "depth", "masks", "instances"):
        (folder / sub).mkdir(parents=True)
    list_rows, poses, mover_rows = [], [], []
    for frame in generate(config, workers=workers):
        name = f"{frame.timestamp:.6f}.png"
        _write_png(folder / "rgb" / name, np.ascontiguousarray(frame.rgb[:, :, ::-1]))
        _write_png(folder / "depth" / name, depth_to_tum_png(frame.depth))
        _write_png(folder / "masks" / name, np.where(frame.mask, 255, 0).astype(np.uint8))
        _write_png(folder / "instances" / name, (frame.object_ids + 1).astype(np.uint8))
        list_rows.append((frame.timestamp, name))
        poses.append(frame.pose)
        for mover, speed in enumerate(frame.mover_speeds):
            x, y, z = frame.mover_poses[mover, :3, 3]
            yaw = np.arctan2(frame.mover_poses[mover, 1, 0], frame.mover_poses[mover, 0, 0])
            mover_rows.append(f"{frame.index},{frame.timestamp:.6f},{mover},{int(speed > 0)},{speed:.6f},"
                              f"{int(np.count_nonzero(frame.object_ids == mover))},{x:.6f},{y:.6f},{z:.6f},{yaw:.6f}")
    header = f"# file: toy sequence (ggd_flow.toy {GENERATOR_VERSION}, seed {config.seed})\n# timestamp filename\n"
    for sub in ("rgb", "depth"):
        (folder / f"{sub}.txt").write_text(
            f"# {'color' if sub == 'rgb' else 'depth'} images\n{header}"
            + "".join(f"{t:.6f} {sub}/{name}\n" for t, name in list_rows))
    write_poses(folder / "groundtruth.txt", np.array([t for t, _ in list_rows]), np.stack(poses), decimals=9,
                header="ground truth trajectory (camera-to-world)\n"
                       f"file: toy sequence (ggd_flow.toy {GENERATOR_VERSION}, seed {config.seed})\n"
                       "timestamp tx ty tz qx qy qz qw")
    (folder / MOVERS_FILE).write_text(
        "frame,timestamp,mover,moving,speed_mps,visible_pixels,x,y,z,yaw_rad\n" + "".join(r + "\n" for r in mover_rows))
    camera = intrinsics(config)
    height, width = config.size
    (folder / "camera.yaml").write_text(
        f"# Pinhole camera of a ggd_flow toy sequence ({config.hfov_deg:g} deg across), {width}x{height}.\n"
        "# Distortion follows OpenCV's order k1 k2 p1 p2 k3.\n"
        f"width: {width}\nheight: {height}\n"
        f"fx: {camera[0, 0]:.9f}\nfy: {camera[1, 1]:.9f}\ncx: {camera[0, 2]:.9f}\ncy: {camera[1, 2]:.9f}\n"
        "distortion: [0.0, 0.0, 0.0, 0.0, 0.0]\n")
    (folder / STAMP_FILE).write_text(json.dumps(stamp(config), indent=2) + "\n")


def _write_png(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise InputDataError(f"could not write {path}; check that the disk is writable and not full")
