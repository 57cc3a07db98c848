"""The toy sequence generator: frames with ground-truth depth, poses and motion masks, pure and deterministic."""

from __future__ import annotations

from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from ggd_flow.geometry import intrinsics_matrix
from ggd_flow.toy.config import ToyConfig
from ggd_flow.toy.raycast import Box
from ggd_flow.toy.render import pixel_rays, shade_surfaces, visible_surfaces
from ggd_flow.toy.scene import build_scene, camera_trajectory, mover_tracks, person_parts

GENERATOR_VERSION = "1"
"""Bump whenever the frames produced for the same config change (folders on disk are then regenerated)."""
START_TIME_S = 0.0
"""Timestamp of frame 0; frame i is at ``START_TIME_S + i / fps`` rounded to microseconds (TUM's %.6f)."""


@dataclass(frozen=True)
class ToyFrame:
    """One rendered frame and its ground truth."""

    index: int
    """Frame number, from 0."""
    timestamp: float
    """Seconds, already rounded to the microseconds written in file names."""
    rgb: np.ndarray
    """``[H, W, 3]`` uint8 image."""
    depth: np.ndarray
    """``[H, W]`` float32 depth (camera z) in metres, 0 where no surface."""
    mask: np.ndarray
    """``[H, W]`` bool, True on pixels whose visible surface is an independently moving object,
    whether it is moving at this instant or standing still (object-level masks, DAVIS-like)."""
    pose: np.ndarray
    """``[4, 4]`` float64 camera-to-world pose."""
    object_ids: np.ndarray
    """``[H, W]`` int16: the mover (0..K-1) seen at each pixel, -1 on the static scene."""
    mover_speeds: np.ndarray
    """``[K]`` float64 walking speed of each mover at this instant, m/s (0: standing still)."""
    mover_poses: np.ndarray
    """``[K, 4, 4]`` float64 object-to-world pose of each mover's box."""


def intrinsics(config: ToyConfig) -> np.ndarray:
    """Pinhole K ``[3, 3]`` of the toy camera: square pixels, ``hfov_deg`` across, principal point at the centre."""
    height, width = config.size
    focal = (width / 2.0) / np.tan(np.deg2rad(config.hfov_deg) / 2.0)
    return intrinsics_matrix(focal, focal, (width - 1) / 2.0, (height - 1) / 2.0)


def generate(config: ToyConfig, workers: int = 1) -> Iterator[ToyFrame]:
    """Render ``config.frames`` frames in order (same config, same bytes, whatever ``workers``).

    ``workers`` > 1 renders that many frames at a time on threads (numpy releases the GIL in the ray casts
    and the texture lookups: 1.5x on two cores), at most ``2 * workers`` frames ahead of the consumer."""
    assert isinstance(workers, int) and workers >= 1, f"workers must be an int >= 1, got {workers!r}"
    scene = build_scene(config)
    tracks = mover_tracks(config, scene)
    poses = camera_trajectory(config)
    camera = intrinsics(config)
    rays = pixel_rays(camera, config.size)
    static_count = len(scene.static_boxes)

    def render_frame(index: int) -> ToyFrame:
        movers = [Box(centre=tracks.centre[index, k], half_size=scene.mover_half_sizes[k], yaw=float(tracks.yaw[index, k]))
                  for k in range(config.movers)]
        drawn, owner = [], []  # the mover boxes ray-cast, and the mover each belongs to
        for k, body in enumerate(movers):
            parts = (person_parts(body, float(tracks.walked[index, k]))
                     if config.articulated and scene.mover_kinds[k] == "person" else [body])
            drawn += parts
            owner += [k] * len(parts)
        boxes = list(scene.static_boxes) + drawn
        looks = list(scene.static_looks) + [scene.mover_looks[k] for k in owner]
        depth, box_index, face = visible_surfaces(boxes, poses[index], camera, rays)
        rgb = shade_surfaces(boxes, looks, scene.textures, scene.lighting, poses[index], camera, rays,
                             depth, box_index, face)
        owner_of_box = np.array([-1] * static_count + owner, np.int16)
        object_ids = np.where(box_index >= 0, owner_of_box[box_index], -1).astype(np.int16)
        mover_poses = np.tile(np.eye(4), (config.movers, 1, 1))
        for k, box in enumerate(movers):
            mover_poses[k, :3, :3] = box.rotation
            mover_poses[k, :3, 3] = box.centre
        return ToyFrame(
            index=index,
            timestamp=round(START_TIME_S + index / config.fps, 6),
            rgb=rgb,
            depth=np.where(np.isfinite(depth), depth, 0.0).astype(np.float32),
            mask=object_ids >= 0,
            pose=poses[index],
            object_ids=object_ids,
            mover_speeds=tracks.speed[index].copy(),
            mover_poses=mover_poses,
        )

    if workers == 1:
        yield from map(render_frame, range(config.frames))
        return
    with ThreadPoolExecutor(workers) as pool:
        ahead: deque[Future[ToyFrame]] = deque()
        try:
            for index in range(config.frames):
                ahead.append(pool.submit(render_frame, index))
                if len(ahead) > 2 * workers:
                    yield ahead.popleft().result()
            while ahead:
                yield ahead.popleft().result()
        finally:  # the consumer stopped early: drop the frames not started
            for future in ahead:
                future.cancel()
