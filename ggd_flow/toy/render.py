"""Rendering one view of boxes: nearest hit per pixel centre, then texture and fixed lighting."""

from __future__ import annotations

import numpy as np

from ggd_flow.geometry import backproject
from ggd_flow.toy.raycast import Box, intersect_box, screen_rect
from ggd_flow.toy.scene import Lighting, Look
from ggd_flow.toy.textures import Texture, sample_texture

UV_AXES = ((1, 2), (0, 2), (0, 1))
"""Box axes spanning the texture coordinates of a face, by the face's normal axis (walls: horizontal, vertical)."""
FACE_UV_SHIFT_M = 0.61
"""Extra texture shift per face, metres, so the faces of one box do not repeat each other."""


def pixel_rays(intrinsics: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Camera-frame ray directions ``[H, W, 3]`` float32 through pixel centres, with z = 1: the
    back-projection of unit depth (computed in float64, then rounded once)."""
    return backproject(np.ones(size, np.float64), intrinsics).astype(np.float32)


def visible_surfaces(boxes: list[Box], pose_wc: np.ndarray, intrinsics: np.ndarray, rays: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Z-buffer of boxes: depth ``[H, W]`` float32 (inf: nothing), box index and face ``[H, W]`` (-1: nothing).

    ``rays [H, W, 3]`` come from :func:`pixel_rays`. Each box is tested only on the pixels of its
    projected bounding rectangle.
    """
    assert rays.ndim == 3 and rays.shape[2] == 3, f"rays is [H, W, 3], got {rays.shape}"
    height, width = rays.shape[:2]
    depth = np.full((height, width), np.inf, np.float32)
    box_index = np.full((height, width), -1, np.int16)
    face = np.full((height, width), -1, np.int8)
    for index, box in enumerate(boxes):
        rect = screen_rect(box, pose_wc, intrinsics, (height, width))
        if rect is None:
            continue
        rows, cols = slice(rect[0], rect[1]), slice(rect[2], rect[3])
        box_depth, box_face = intersect_box(box, pose_wc, rays[rows, cols].reshape(-1, 3))
        box_depth = box_depth.reshape(rect[1] - rect[0], rect[3] - rect[2])
        nearer = box_depth < depth[rows, cols]
        depth[rows, cols][nearer] = box_depth[nearer]
        box_index[rows, cols][nearer] = index
        face[rows, cols][nearer] = box_face.reshape(box_depth.shape)[nearer]
    return depth, box_index, face


def shade_surfaces(boxes: list[Box], looks: list[Look], textures: tuple[Texture, ...], lighting: Lighting,
                   pose_wc: np.ndarray, intrinsics: np.ndarray, rays: np.ndarray, depth: np.ndarray,
                   box_index: np.ndarray, face: np.ndarray) -> np.ndarray:
    """RGB ``[H, W, 3]`` uint8 of the visible surfaces found by :func:`visible_surfaces` (black where none).

    Colour = texture albedo x Lambertian irradiance from the fixed lights, so a surface point has
    the same colour from every viewpoint.
    """
    height, width = depth.shape
    rays_flat = rays.reshape(-1, 3)
    depth_flat = depth.reshape(-1)
    face_flat = face.reshape(-1)
    box_flat = box_index.reshape(-1)
    colour = np.zeros((height * width, 3), np.float32)
    for index in np.unique(box_flat[box_flat >= 0]):
        box, look = boxes[index], looks[index]
        pixels = np.flatnonzero(box_flat == index)
        rays_world = rays_flat[pixels].astype(np.float64) @ pose_wc[:3, :3].T  # [P, 3], not normalised
        points_world = rays_world * depth_flat[pixels, None] + pose_wc[:3, 3]
        points_local = (points_world - box.centre) @ box.rotation  # [P, 3]
        normals = box.outward_normals() * (-1.0 if box.inside else 1.0)  # facing into the free space
        pixel_faces = face_flat[pixels]
        for face_code in np.unique(pixel_faces):
            on_face = np.flatnonzero(pixel_faces == face_code)
            uv_axes = list(UV_AXES[face_code // 2])
            coords = (points_local[on_face][:, uv_axes] + box.half_size[uv_axes]
                      + np.asarray(look.uv_offset) + face_code * FACE_UV_SHIFT_M)
            ray_length = np.linalg.norm(rays_world[on_face], axis=1)
            cosine = np.abs(rays_world[on_face] @ normals[face_code]) / ray_length
            # Pixel size on the surface: geometric mean of its two axes (one stretched by the slant).
            footprint = depth_flat[pixels[on_face]] * ray_length / (intrinsics[0, 0] * np.sqrt(np.maximum(cosine, 0.05)))
            albedo = sample_texture(textures[look.face_textures[face_code]], coords, footprint)
            irradiance = lighting.shade(points_world[on_face], normals[face_code])
            colour[pixels[on_face]] = albedo * irradiance[:, None]
    return np.clip(np.rint(colour * 255.0), 0, 255).astype(np.uint8).reshape(height, width, 3)
