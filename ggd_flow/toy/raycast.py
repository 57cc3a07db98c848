"""Analytic ray casting of boxes: everything in the toy scene (room, furniture, movers) is a box.

A box is an oriented cuboid (a yaw about the world's vertical axis, after an optional pitch about
its own y axis for a swinging limb). The room is a box seen from inside: its visible surface is
where rays leave it. Rays come from one camera centre with camera-frame directions whose z
component is 1, so the ray parameter of a hit *is* its depth.

``intersect_box`` is the vectorised slab test used for rendering; ``intersect_box_reference`` is a
plain per-ray, per-face test that the tests compare it against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NEAR_M = 1e-3
"""Hits closer than this to the camera centre are ignored (the camera is never inside an object)."""


@dataclass(frozen=True)
class Box:
    """An oriented box in the world (z up)."""

    centre: np.ndarray
    """``[3]`` world position of the box centre, metres."""
    half_size: np.ndarray
    """``[3]`` half extents along the box's own x, y, z axes, metres."""
    yaw: float = 0.0
    """Rotation about the world z axis, radians (box x axis = world (cos yaw, sin yaw, 0) when ``pitch`` is 0)."""
    inside: bool = False
    """True for the room: the camera is inside and sees the faces where rays leave the box."""
    pitch: float = 0.0
    """Rotation about the box's own y axis, radians, applied before the yaw: a limb swinging along the heading."""

    @property
    def rotation(self) -> np.ndarray:
        """Box-to-world rotation ``[3, 3]``: ``R_z(yaw) R_y(pitch)``."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        yawed = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        if self.pitch == 0.0:  # upright boxes keep exactly the old matrix (and so the old frames' bytes)
            return yawed
        cp, sp = np.cos(self.pitch), np.sin(self.pitch)
        return yawed @ np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])

    def corners(self) -> np.ndarray:
        """The 8 corners ``[8, 3]`` in world coordinates."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)
        return (signs * self.half_size) @ self.rotation.T + self.centre

    def outward_normals(self) -> np.ndarray:
        """World-frame outward normals ``[6, 3]`` of the faces, in face order (-x, +x, -y, +y, -z, +z)."""
        signed_axes = np.repeat(np.eye(3), 2, axis=0) * np.tile([-1.0, 1.0], 3)[:, None]
        return signed_axes @ self.rotation.T


def face_index(axis: np.ndarray, positive: np.ndarray) -> np.ndarray:
    """Face code ``2 * axis + positive`` (order -x, +x, -y, +y, -z, +z), int8."""
    return (2 * axis + positive).astype(np.int8)


def intersect_box(box: Box, pose_wc: np.ndarray, dirs_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Depth ``[N]`` (float32, inf where missed) and face ``[N]`` (int8, -1 where missed) of the visible hit.

    ``pose_wc [4, 4]`` is the camera-to-world pose; ``dirs_cam [N, 3]`` float32 ray directions in the
    camera frame with z = 1.
    """
    assert pose_wc.shape == (4, 4), f"pose_wc is [4, 4], got {pose_wc.shape}"
    assert dirs_cam.ndim == 2 and dirs_cam.shape[1] == 3, f"dirs_cam is [N, 3], got {dirs_cam.shape}"
    box_rot = box.rotation
    origin_local = (box_rot.T @ (pose_wc[:3, 3] - box.centre)).astype(np.float32)  # [3]
    cam_to_local = (pose_wc[:3, :3].T @ box_rot).astype(np.float32)  # R_b^T R_wc, transposed for row vectors
    dirs_local = dirs_cam @ cam_to_local  # [N, 3]
    half = box.half_size.astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):  # rays parallel to a slab give +-inf, which the min/max handle
        inverse = np.float32(1.0) / dirs_local
        t_low = (-half - origin_local) * inverse  # [N, 3] ray parameter where each slab's planes are crossed
        t_high = (half - origin_local) * inverse
    t_enter_axes = np.minimum(t_low, t_high)
    t_leave_axes = np.maximum(t_low, t_high)
    t_enter = t_enter_axes.max(axis=1)
    t_leave = t_leave_axes.min(axis=1)
    if box.inside:
        axis = t_leave_axes.argmin(axis=1)
        depth = t_leave
        hit = (t_enter <= t_leave) & (t_leave > NEAR_M)
        positive = np.take_along_axis(dirs_local, axis[:, None], 1)[:, 0] > 0  # leaving through the + face
    else:
        axis = t_enter_axes.argmax(axis=1)
        depth = t_enter
        hit = (t_enter <= t_leave) & (t_enter > NEAR_M)
        positive = np.take_along_axis(dirs_local, axis[:, None], 1)[:, 0] < 0  # entering through the + face
    depth = np.where(hit, depth, np.float32(np.inf)).astype(np.float32)
    face = np.where(hit, face_index(axis, positive), np.int8(-1)).astype(np.int8)
    return depth, face


def intersect_box_reference(box: Box, pose_wc: np.ndarray, dirs_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Same contract as :func:`intersect_box`, one ray and one face plane at a time (float64).

    The visible hit is the nearest positive crossing of a face plane that lands inside that face:
    for a box seen from outside that is the entry point, from inside the exit point.
    """
    box_rot = box.rotation
    origin_world = pose_wc[:3, 3]
    depth = np.full(len(dirs_cam), np.inf, np.float32)
    face = np.full(len(dirs_cam), -1, np.int8)
    for ray, dir_cam in enumerate(np.asarray(dirs_cam, np.float64)):
        origin = box_rot.T @ (origin_world - box.centre)
        direction = box_rot.T @ (pose_wc[:3, :3] @ dir_cam)
        for axis in range(3):
            for positive in (0, 1):
                if direction[axis] == 0.0:
                    continue
                plane = box.half_size[axis] if positive else -box.half_size[axis]
                t = (plane - origin[axis]) / direction[axis]
                point = origin + t * direction
                others = [a for a in range(3) if a != axis]
                inside_face = all(abs(point[a]) <= box.half_size[a] + 1e-9 for a in others)
                if inside_face and NEAR_M < t < depth[ray]:
                    depth[ray] = t
                    face[ray] = 2 * axis + positive
    return depth, face


def screen_rect(box: Box, pose_wc: np.ndarray, intrinsics: np.ndarray,
                size: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """Pixel rectangle ``(row0, row1, col0, col1)`` (end-exclusive) that contains the box's image, or None.

    The projected corners bound the image of a convex box. A box straddling the camera plane (or
    the room, seen from inside) gets the whole frame; a box entirely behind the camera or outside
    the frame gets None.
    """
    height, width = size
    if box.inside:
        return (0, height, 0, width)
    world_to_cam = pose_wc[:3, :3].T
    corners_cam = (box.corners() - pose_wc[:3, 3]) @ world_to_cam.T  # [8, 3]
    z = corners_cam[:, 2]
    if np.all(z <= NEAR_M):
        return None
    if np.any(z <= NEAR_M):
        return (0, height, 0, width)
    u = intrinsics[0, 0] * corners_cam[:, 0] / z + intrinsics[0, 2]
    v = intrinsics[1, 1] * corners_cam[:, 1] / z + intrinsics[1, 2]
    # One pixel of margin so rounding in the projection never drops a pixel the ray test would hit.
    col0, col1 = max(int(np.floor(u.min())) - 1, 0), min(int(np.ceil(u.max())) + 2, width)
    row0, row1 = max(int(np.floor(v.min())) - 1, 0), min(int(np.ceil(v.max())) + 2, height)
    if col0 >= col1 or row0 >= row1:
        return None
    return (row0, row1, col0, col1)
