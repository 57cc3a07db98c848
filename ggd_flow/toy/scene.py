"""Layout, appearance and motion of the toy scene: a furnished room, walkers and a handheld camera.

World frame: z up, the camera looks roughly along +y into the room.

* Room 9.2 x 7 x 2.8 m: floor, ceiling, a brick back wall 5.7 m in front of the camera, plaster
  side and front walls. Furniture: cabinets and shelves against the back wall (one with a box on
  top), a low bench in front of the walking lanes and a floor-to-ceiling pillar to one side, so
  movers are sometimes occluded by static objects.
* Movers walk on ``LANES`` (lines of constant y) along stadium-shaped loops, so no two ever
  collide. Mover 0 walks a short loop in view and stands still for the ``pause`` stretch (the
  transiently static case); the others cross the whole room, leaving the view at both ends. The
  first crosser is phased to pass the middle of the view at mid-sequence, so a sequence long
  enough to cross (about 3 s) sees it enter and leave. With ``articulated``, people are six boxes
  (head, torso, swinging legs and arms) instead of one: a non-rigid mover.
* The camera sways slowly (sums of sinusoids in eye position and look-at target, advanced at
  ``speed`` times real time) with a small hand tremor on top.

Each part draws from its own random stream (``rng(seed, part)``): changing the number of movers
does not move the furniture, and mover k looks the same whatever the number of movers.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ggd_flow.toy.config import MAX_MOVERS, ToyConfig
from ggd_flow.toy.raycast import Box
from ggd_flow.toy.textures import Texture, material_texture

ROOM_MIN = np.array([-4.6, -2.0, 0.0])
"""Room corner (x, y, z) with the smallest coordinates, metres."""
ROOM_MAX = np.array([4.6, 5.0, 2.8])
"""Room corner with the largest coordinates, metres."""
LANES = (1.45, 2.25, 3.05, 3.85)
"""y of the walking lanes, metres; 0.8 m apart, wider than a mover sweeps while turning."""
PAUSER_LANE = 1
"""Lane of mover 0; the crossers fill the others in ``CROSSER_LANES`` order, two per lane at most."""
CROSSER_LANES = (0, 2, 3, 0, 2, 3)
CROSSER_X = (-3.8, 3.8)
"""x range of a crosser's loop: out of the view of any camera pose at both ends."""
TURN_RADIUS_M = 0.1
"""Radius of the U-turns at the ends of a loop (the return leg is 2 radii further back)."""
GAIT_STRIDE_M = 1.4
"""Distance an articulated person walks per gait cycle (two steps), metres."""
LEG_SWING_RAD = 0.4
"""Peak swing of a leg about the hip, radians (about 23 degrees each way)."""
ARM_SWING_RAD = 0.3
"""Peak swing of an arm about the shoulder, radians."""
EYE_CENTRE = np.array([0.0, -0.7, 1.45])
"""Mean camera position, metres."""
TARGET_CENTRE = np.array([0.0, 3.0, 1.0])
"""Mean look-at point, metres."""

assert len(CROSSER_LANES) + 1 == MAX_MOVERS


@dataclass(frozen=True)
class Look:
    """How a box is textured."""

    face_textures: tuple[int, int, int, int, int, int]
    """Texture index of each face, in face order (-x, +x, -y, +y, -z, +z)."""
    uv_offset: tuple[float, float]
    """Shift of the texture on the box's faces, metres (so boxes sharing a texture differ)."""


@dataclass(frozen=True)
class Lighting:
    """Fixed lights: the shading of a surface point depends on its position and normal, never on the viewer."""

    ambient: float
    """Uniform light reaching every surface."""
    sun_dir: np.ndarray
    """``[3]`` unit vector towards a distant light."""
    sun: float
    """Strength of the distant light."""
    lamp_pos: np.ndarray
    """``[3]`` position of a point light under the ceiling, metres."""
    lamp: float
    """Strength of the point light at distance 0."""
    lamp_range_m: float
    """Distance at which the point light has fallen to half strength."""

    def shade(self, points: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """Lambertian irradiance ``[N]`` float32 at world points ``[N, 3]`` on a surface with unit ``normal [3]``."""
        assert points.ndim == 2 and points.shape[1] == 3, f"points is [N, 3], got {points.shape}"
        to_lamp = self.lamp_pos - points
        distance = np.linalg.norm(to_lamp, axis=1)
        lamp_cos = np.maximum(to_lamp @ normal / distance, 0.0)
        falloff = 1.0 / (1.0 + (distance / self.lamp_range_m) ** 2)
        sun_cos = max(float(self.sun_dir @ normal), 0.0)
        return (self.ambient + self.sun * sun_cos + self.lamp * lamp_cos * falloff).astype(np.float32)


@dataclass(frozen=True)
class Scene:
    """Everything static about a toy sequence: textures, static boxes, mover shapes, lights."""

    textures: tuple[Texture, ...]
    """All textures; ``Look.face_textures`` index into it."""
    static_boxes: tuple[Box, ...]
    """The room (first, seen from inside) and the furniture."""
    static_looks: tuple[Look, ...]
    """Texturing of each static box."""
    mover_half_sizes: np.ndarray
    """``[K, 3]`` half extents of each mover's box (x along its heading), metres."""
    mover_kinds: tuple[str, ...]
    """What each mover is: ``"person"``, ``"cart"`` or ``"robot"`` (people get limbs when articulated)."""
    mover_looks: tuple[Look, ...]
    """Texturing of each mover."""
    lighting: Lighting


@dataclass(frozen=True)
class MoverTracks:
    """Where each mover is at each frame."""

    centre: np.ndarray
    """``[N, K, 3]`` box centre in the world, metres."""
    yaw: np.ndarray
    """``[N, K]`` heading about world z, radians."""
    speed: np.ndarray
    """``[N, K]`` walking speed at the frame's time, m/s (exactly 0 while standing still)."""
    walked: np.ndarray
    """``[N, K]`` distance along the loop, metres (constant while standing still): the phase of a person's gait."""


def rng(seed: int, part: int) -> np.random.Generator:
    """The random stream of one part of the scene."""
    return np.random.default_rng([seed, part])


def build_scene(config: ToyConfig) -> Scene:
    """Textures, room, furniture, mover shapes and lights for ``config.seed`` and ``config.movers``."""
    texture_rng = rng(config.seed, 0)
    layout_rng = rng(config.seed, 1)
    textures = [material_texture(texture_rng, material)
                for material in (str(layout_rng.choice(["wood", "gravel"])), "ceiling", "brick", "plaster", "plaster")]
    floor, ceiling, back, side, front = range(5)
    room = Box(centre=(ROOM_MIN + ROOM_MAX) / 2, half_size=(ROOM_MAX - ROOM_MIN) / 2, inside=True)
    boxes = [room]
    looks = [Look(face_textures=(side, side, front, back, floor, ceiling), uv_offset=(0.0, 0.0))]
    for box in _furniture(layout_rng):
        textures.append(material_texture(texture_rng, str(layout_rng.choice(["photo", "wood", "gravel", "photo"]))))
        boxes.append(box)
        looks.append(_single_texture_look(layout_rng, len(textures) - 1))
    half_sizes = []
    kinds = []
    mover_looks = []
    for mover in range(config.movers):
        mover_rng = rng(config.seed, 100 + mover)
        kind, half_size = _mover_shape(mover_rng, person=mover == 0)
        kinds.append(kind)
        half_sizes.append(half_size)
        textures.append(material_texture(mover_rng, "photo"))
        mover_looks.append(_single_texture_look(mover_rng, len(textures) - 1))
    light_rng = rng(config.seed, 3)
    sun_dir = np.array([light_rng.uniform(-0.5, 0.5), light_rng.uniform(-0.9, -0.3), 1.0])
    lighting = Lighting(
        ambient=0.45, sun_dir=sun_dir / np.linalg.norm(sun_dir), sun=0.3,
        lamp_pos=np.array([light_rng.uniform(-1.5, 1.5), light_rng.uniform(1.0, 3.0), ROOM_MAX[2] - 0.3]),
        lamp=0.7, lamp_range_m=3.0)
    return Scene(textures=tuple(textures), static_boxes=tuple(boxes), static_looks=tuple(looks),
                 mover_half_sizes=np.array(half_sizes, np.float64).reshape(config.movers, 3), mover_kinds=tuple(kinds),
                 mover_looks=tuple(mover_looks), lighting=lighting)


def _single_texture_look(look_rng: np.random.Generator, texture: int) -> Look:
    """All faces with one texture, shifted by a random offset."""
    offset = look_rng.uniform(0.0, 2.0, 2)
    return Look(face_textures=(texture,) * 6, uv_offset=(float(offset[0]), float(offset[1])))


def _furniture(layout_rng: np.random.Generator) -> list[Box]:
    """Cabinets against the back wall (one carrying a small box), a bench and a pillar."""
    boxes = []
    x = ROOM_MIN[0] + layout_rng.uniform(0.1, 0.6)
    while True:
        half = np.array([layout_rng.uniform(0.4, 0.9), layout_rng.uniform(0.18, 0.3), layout_rng.uniform(0.25, 1.0)])
        if x + 2 * half[0] > ROOM_MAX[0] - 0.1:
            break
        boxes.append(Box(centre=np.array([x + half[0], ROOM_MAX[1] - half[1] - 0.02, half[2]]), half_size=half))
        x += 2 * half[0] + layout_rng.uniform(0.2, 1.2)
    low = min(boxes, key=lambda b: b.half_size[2])
    top = np.array([layout_rng.uniform(0.12, 0.25), layout_rng.uniform(0.1, 0.18), layout_rng.uniform(0.1, 0.25)])
    boxes.append(Box(centre=low.centre + np.array([layout_rng.uniform(-0.5, 0.5) * low.half_size[0], 0.0,
                                                   low.half_size[2] + top[2]]),
                     half_size=top, yaw=layout_rng.uniform(-0.5, 0.5)))
    bench = np.array([layout_rng.uniform(0.5, 0.8), layout_rng.uniform(0.15, 0.2), layout_rng.uniform(0.2, 0.35)])
    bench_x = layout_rng.uniform(-1.5, 1.5)
    boxes.append(Box(centre=np.array([bench_x, 0.85, bench[2]]), half_size=bench, yaw=layout_rng.uniform(-0.1, 0.1)))
    pillar_side = -1.0 if bench_x > 0 else 1.0
    pillar = np.array([layout_rng.uniform(0.15, 0.25), layout_rng.uniform(0.15, 0.25), ROOM_MAX[2] / 2])
    boxes.append(Box(centre=np.array([pillar_side * layout_rng.uniform(2.4, 3.4), layout_rng.uniform(0.3, 0.9),
                                      pillar[2]]), half_size=pillar))
    return boxes


def _mover_shape(mover_rng: np.random.Generator, person: bool) -> tuple[str, np.ndarray]:
    """Kind and half extents: a person (tall and thin), a cart (long and low) or a robot (squat), x along the heading."""
    kind = "person" if person else str(mover_rng.choice(["person", "person", "cart", "robot"]))
    if kind == "person":
        return kind, np.array([mover_rng.uniform(0.12, 0.15), mover_rng.uniform(0.2, 0.25), mover_rng.uniform(0.8, 0.9)])
    if kind == "cart":
        return kind, np.array([mover_rng.uniform(0.25, 0.32), mover_rng.uniform(0.18, 0.24), mover_rng.uniform(0.4, 0.5)])
    return kind, np.array([mover_rng.uniform(0.18, 0.22), mover_rng.uniform(0.18, 0.22), mover_rng.uniform(0.35, 0.6)])


def person_parts(body: Box, walked_m: float) -> list[Box]:
    """The six boxes (torso, head, right leg, right arm, left leg, left arm) of a person whose rigid box is ``body``,
    after walking ``walked_m`` metres (the gait's phase).

    The parts fill the body box's height and width: legs from the floor to the hips (the box centre), torso and
    head above, arms hanging from the shoulders beside the torso. Legs and arms swing about the person's lateral
    axis, each leg against the other and each arm against its leg, one cycle per ``GAIT_STRIDE_M`` walked, so a
    person standing still holds its pose.
    """
    hx, hy, hz = body.half_size
    phase = np.sin(2.0 * np.pi * walked_m / GAIT_STRIDE_M)
    torso_hy = 0.62 * hy
    # (pivot in the body frame [3], half size [3], distance the part hangs below its pivot, swing angle)
    layout = [((0.0, 0.0, 0.32 * hz), (hx, torso_hy, 0.32 * hz), 0.0, 0.0),
              ((0.0, 0.0, 0.82 * hz), (0.8 * hx, 0.4 * hy, 0.18 * hz), 0.0, 0.0)]
    for side in (-1.0, 1.0):
        layout.append(((0.0, side * 0.35 * hy, 0.0), (0.7 * hx, 0.28 * hy, 0.5 * hz), 0.5 * hz, side * LEG_SWING_RAD * phase))
        layout.append(((0.0, side * (torso_hy + 0.18 * hy), 0.6 * hz), (0.5 * hx, 0.18 * hy, 0.3 * hz), 0.3 * hz,
                       -side * ARM_SWING_RAD * phase))
    parts = []
    for pivot, half_size, hang_m, swing in layout:
        part = Box(centre=body.centre, half_size=np.array(half_size), yaw=body.yaw, pitch=float(swing))
        parts.append(replace(part, centre=body.centre + body.rotation @ np.array(pivot)
                             - part.rotation @ np.array([0.0, 0.0, hang_m])))
    return parts


def mover_tracks(config: ToyConfig, scene: Scene) -> MoverTracks:
    """Per-frame centre, heading and speed of every mover."""
    frames, movers = config.frames, config.movers
    substeps = 16  # the walked distance is integrated on a grid 16x finer than the frames
    times = np.arange((frames - 1) * substeps + 1) / (config.fps * substeps)
    centre = np.zeros((frames, movers, 3))
    yaw = np.zeros((frames, movers))
    speed = np.zeros((frames, movers))
    walked_m = np.zeros((frames, movers))
    for mover in range(movers):
        if mover == 0:
            mover_rng = rng(config.seed, 200)
            middle = mover_rng.uniform(-0.5, 0.5)
            x_range = (middle - 1.0, middle + 1.0)
            lane = PAUSER_LANE
            walking = 0.7 * config.mover_speed * _pause_profile(times, config.duration, config.pause)
            start = mover_rng.uniform(0.0, _loop_length(x_range))
        else:
            x_range = CROSSER_X
            lane = CROSSER_LANES[mover - 1]
            lane_rng = rng(config.seed, 300 + lane)
            lane_speed = config.mover_speed * (1.5 if lane == CROSSER_LANES[0] else lane_rng.uniform(1.2, 1.6))
            walking = np.full_like(times, lane_speed)
            if lane == CROSSER_LANES[0]:  # the first crosser passes x = 0 on its outward leg at mid-sequence
                start = -x_range[0] - lane_speed * config.duration / 2
            else:
                start = lane_rng.uniform(0.0, _loop_length(x_range))
            if mover > len(set(CROSSER_LANES)):  # second walker of a lane: half a loop behind the first
                start += _loop_length(x_range) / 2
        step_m = (walking[1:] + walking[:-1]) / 2 * (times[1] - times[0]) if len(times) > 1 else walking[:0]
        walked = (start + np.concatenate([[0.0], np.cumsum(step_m)]))[::substeps]  # trapezoid rule
        x, y, heading = _stadium(walked, x_range, LANES[lane])
        centre[:, mover] = np.stack([x, y, np.full_like(x, scene.mover_half_sizes[mover, 2])], axis=1)
        yaw[:, mover] = heading
        speed[:, mover] = walking[::substeps]
        walked_m[:, mover] = walked
    return MoverTracks(centre=centre, yaw=yaw, speed=speed, walked=walked_m)


def _pause_profile(times: np.ndarray, duration: float, pause: tuple[float, float]) -> np.ndarray:
    """Speed factor ``[T]``: 1 while walking, exactly 0 during the pause, smooth ramps before and after."""
    stop, restart = pause[0] * duration, pause[1] * duration
    ramp = min(0.5, 0.1 * duration)
    slowing = np.clip((stop - times) / ramp, 0.0, 1.0)
    starting = np.clip((times - restart) / ramp, 0.0, 1.0)
    factor = np.where(times < stop, slowing, np.where(times > restart, starting, 0.0))
    return factor * factor * (3.0 - 2.0 * factor)


def _loop_length(x_range: tuple[float, float]) -> float:
    return 2.0 * (x_range[1] - x_range[0]) + 2.0 * np.pi * TURN_RADIUS_M


def _stadium(walked: np.ndarray, x_range: tuple[float, float], lane_y: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position ``x, y`` and heading ``[T]`` after walking ``walked [T]`` metres along a lane loop.

    The loop goes out along ``y = lane_y`` towards +x, turns, and comes back along
    ``y = lane_y + 2 * TURN_RADIUS_M`` towards -x.
    """
    straight = x_range[1] - x_range[0]
    arc = np.pi * TURN_RADIUS_M
    s = np.mod(walked, 2 * straight + 2 * arc)
    x = np.empty_like(s)
    y = np.empty_like(s)
    heading = np.empty_like(s)
    out_leg = s < straight
    far_turn = (s >= straight) & (s < straight + arc)
    back_leg = (s >= straight + arc) & (s < 2 * straight + arc)
    near_turn = s >= 2 * straight + arc
    x[out_leg], y[out_leg], heading[out_leg] = x_range[0] + s[out_leg], lane_y, 0.0
    angle = (s[far_turn] - straight) / TURN_RADIUS_M  # 0 -> pi around the far end
    x[far_turn] = x_range[1] + TURN_RADIUS_M * np.sin(angle)
    y[far_turn] = lane_y + TURN_RADIUS_M * (1.0 - np.cos(angle))
    heading[far_turn] = angle
    x[back_leg] = x_range[1] - (s[back_leg] - straight - arc)
    y[back_leg], heading[back_leg] = lane_y + 2 * TURN_RADIUS_M, np.pi
    angle = (s[near_turn] - 2 * straight - arc) / TURN_RADIUS_M
    x[near_turn] = x_range[0] - TURN_RADIUS_M * np.sin(angle)
    y[near_turn] = lane_y + TURN_RADIUS_M * (1.0 + np.cos(angle))
    heading[near_turn] = np.pi + angle
    return x, y, heading


def camera_trajectory(config: ToyConfig) -> np.ndarray:
    """Camera-to-world poses ``[N, 4, 4]`` of a handheld camera sweeping the room."""
    camera_rng = rng(config.seed, 2)
    times = np.arange(config.frames) / config.fps  # [N] seconds
    path_time = config.speed * times  # the slow sway advances at `speed` times real time
    eye = EYE_CENTRE + _sway(camera_rng, path_time, amplitude=(0.4, 0.15, 0.06), frequency=(0.09, 0.13, 0.2))
    target = TARGET_CENTRE + _sway(camera_rng, path_time, amplitude=(1.1, 0.5, 0.3), frequency=(0.08, 0.05, 0.11))
    roll = np.deg2rad(1.5) * np.sin(2 * np.pi * 0.07 * path_time + camera_rng.uniform(0, 2 * np.pi))
    # Hand tremor runs in real time: a few millimetres and tenths of a degree at 1-3 Hz.
    eye = eye + config.shake * _tremor(camera_rng, times, amplitude=0.002)
    tilt = config.shake * _tremor(camera_rng, times, amplitude=np.deg2rad(0.15))  # [N, 3] small rotation vector

    forward = target - eye
    forward /= np.linalg.norm(forward, axis=1, keepdims=True)
    right = np.cross(forward, np.array([0.0, 0.0, 1.0]))
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    down = np.cross(forward, right)
    look_at = np.stack([right, down, forward], axis=2)  # columns: camera x, y, z in the world
    poses = np.tile(np.eye(4), (config.frames, 1, 1))
    for frame in range(config.frames):
        poses[frame, :3, :3] = look_at[frame] @ _rotation_z(roll[frame]) @ _small_rotation(tilt[frame])
    poses[:, :3, 3] = eye
    return poses


def _sway(camera_rng: np.random.Generator, path_time: np.ndarray, amplitude: tuple[float, float, float],
          frequency: tuple[float, float, float]) -> np.ndarray:
    """``[N, 3]`` slow periodic offsets with random amplitudes (+-20 %) and phases."""
    scale = np.asarray(amplitude) * camera_rng.uniform(0.8, 1.2, 3)
    phase = camera_rng.uniform(0.0, 2 * np.pi, 3)
    return scale * np.sin(2 * np.pi * np.asarray(frequency) * path_time[:, None] + phase)


def _tremor(camera_rng: np.random.Generator, times: np.ndarray, amplitude: float) -> np.ndarray:
    """``[N, 3]`` sums of three 1-3 Hz sinusoids per axis, each of about ``amplitude``."""
    frequency = camera_rng.uniform(1.0, 3.0, (3, 3))
    phase = camera_rng.uniform(0.0, 2 * np.pi, (3, 3))
    waves = np.sin(2 * np.pi * frequency[None] * times[:, None, None] + phase[None])  # [N, 3 axes, 3 waves]
    return amplitude * waves.sum(axis=2) / np.sqrt(1.5)


def _rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _small_rotation(rotation_vector: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for a rotation vector ``[3]``."""
    angle = float(np.linalg.norm(rotation_vector))
    if angle < 1e-12:
        return np.eye(3)
    axis = rotation_vector / angle
    cross = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * cross + (1.0 - np.cos(angle)) * cross @ cross
