"""Articulated people in the toy generator (``ToyConfig.articulated``): limbs that swing, exact masks, same scene."""

from __future__ import annotations

import numpy as np
import pytest

from ggd_flow.toy import ToyConfig, ToyFrame, generate, intrinsics
from ggd_flow.toy.raycast import Box
from ggd_flow.toy.render import pixel_rays, visible_surfaces
from ggd_flow.toy.scene import (ARM_SWING_RAD, GAIT_STRIDE_M, LEG_SWING_RAD, build_scene, mover_tracks,
                                person_parts)

CONFIG = ToyConfig(seed=2, size=(60, 80), frames=40, movers=3, articulated=True)
BODY = Box(centre=np.array([0.5, 2.0, 0.85]), half_size=np.array([0.13, 0.22, 0.85]), yaw=0.6)


@pytest.fixture(scope="module")
def frames() -> list[ToyFrame]:
    return list(generate(CONFIG))


@pytest.fixture(scope="module")
def rigid_frames() -> list[ToyFrame]:
    return list(generate(ToyConfig(seed=2, size=(60, 80), frames=40, movers=3)))


def _corners(boxes: list[Box]) -> np.ndarray:
    return np.concatenate([box.corners() for box in boxes])  # [8 * parts, 3]


def test_parts_stand_upright_inside_the_body_box_at_mid_stride():
    parts = person_parts(BODY, walked_m=0.0)
    assert len(parts) == 6 and all(part.pitch == 0.0 and part.yaw == BODY.yaw for part in parts)
    local = (_corners(parts) - BODY.centre) @ BODY.rotation  # [48, 3] in the body's frame
    assert np.all(np.abs(local) <= BODY.half_size + 1e-9)
    assert local[:, 2].min() == pytest.approx(-BODY.half_size[2]) and local[:, 2].max() == pytest.approx(BODY.half_size[2])


def test_legs_swing_against_each_other_and_arms_against_their_legs():
    parts = person_parts(BODY, walked_m=GAIT_STRIDE_M / 4)  # peak of the swing
    torso, head, right_leg, right_arm, left_leg, left_arm = parts  # the body's +y is its left
    assert torso.pitch == head.pitch == 0.0
    assert (right_leg.pitch, left_leg.pitch) == pytest.approx((-LEG_SWING_RAD, LEG_SWING_RAD))
    assert (right_arm.pitch, left_arm.pitch) == pytest.approx((ARM_SWING_RAD, -ARM_SWING_RAD))
    # A leg stays on its hip (the body centre, off to its side) and its foot above the floor.
    for leg, side in ((right_leg, -1.0), (left_leg, 1.0)):
        hip = leg.centre + leg.rotation @ np.array([0.0, 0.0, leg.half_size[2]])
        hip_local = (hip - BODY.centre) @ BODY.rotation
        np.testing.assert_allclose(hip_local, [0.0, side * 0.35 * BODY.half_size[1], 0.0], atol=1e-12)
    floor = BODY.centre[2] - BODY.half_size[2]
    assert _corners(parts)[:, 2].min() >= floor - 1e-9
    # The swing moves the feet along the heading: non-rigid, one cycle per stride.
    np.testing.assert_allclose([p.pitch for p in person_parts(BODY, GAIT_STRIDE_M * 5 / 4)], [p.pitch for p in parts],
                               atol=1e-12)


def test_masks_are_exactly_the_pixels_where_a_part_of_a_mover_is_nearest(frames):
    scene = build_scene(CONFIG)
    tracks = mover_tracks(CONFIG, scene)
    assert scene.mover_kinds[0] == "person" and "person" in scene.mover_kinds
    camera = intrinsics(CONFIG)
    rays = pixel_rays(camera, CONFIG.size)
    for frame in frames[::4]:
        static_depth, _, _ = visible_surfaces(list(scene.static_boxes), frame.pose, camera, rays)
        mover_depths = []
        for mover, kind in enumerate(scene.mover_kinds):
            body = Box(centre=tracks.centre[frame.index, mover], half_size=scene.mover_half_sizes[mover],
                       yaw=float(tracks.yaw[frame.index, mover]))
            boxes = person_parts(body, float(tracks.walked[frame.index, mover])) if kind == "person" else [body]
            mover_depths.append(visible_surfaces(boxes, frame.pose, camera, rays)[0])
        nearest = np.min(mover_depths, axis=0)
        np.testing.assert_array_equal(frame.mask, nearest < static_depth, err_msg=f"frame {frame.index}")
        np.testing.assert_array_equal(frame.object_ids, np.where(frame.mask, np.argmin(mover_depths, axis=0), -1))
        np.testing.assert_allclose(frame.depth[frame.mask], nearest[frame.mask], rtol=1e-6)
    assert sum(f.mask.sum() for f in frames) > 0.02 * frames[0].mask.size * len(frames)


def test_articulation_changes_only_the_people(frames, rigid_frames):
    """Same room, camera, mover paths and speeds; the people's pixels are a thinner, moving silhouette."""
    for articulated, rigid in zip(frames, rigid_frames):
        for field in ("pose", "mover_poses", "mover_speeds"):
            np.testing.assert_array_equal(getattr(articulated, field), getattr(rigid, field))
        static = ~articulated.mask & ~rigid.mask
        np.testing.assert_array_equal(articulated.rgb[static], rigid.rgb[static])
        np.testing.assert_array_equal(articulated.depth[static], rigid.depth[static])
    articulated_area = sum(f.mask.sum() for f in frames)
    rigid_area = sum(f.mask.sum() for f in rigid_frames)
    assert 0.3 * rigid_area < articulated_area < rigid_area  # limbs leave gaps in the box's silhouette


def test_a_person_standing_still_holds_its_pose_and_swings_its_legs_while_walking():
    config = ToyConfig(seed=1, size=(60, 80), frames=120, movers=1, articulated=True)  # tracks only: nothing rendered
    scene = build_scene(config)
    tracks = mover_tracks(config, scene)
    paused = np.flatnonzero(tracks.speed[:, 0] == 0.0)
    walking = np.flatnonzero(tracks.speed[:, 0] > 0.5)
    assert len(paused) > 5 and len(walking) > 5

    def parts(index: int) -> list[Box]:
        body = Box(centre=tracks.centre[index, 0], half_size=scene.mover_half_sizes[0], yaw=float(tracks.yaw[index, 0]))
        return person_parts(body, float(tracks.walked[index, 0]))

    held = _corners(parts(paused[0]))
    for index in paused[1:]:
        np.testing.assert_array_equal(_corners(parts(index)), held)
    leg_pitches = [parts(index)[2].pitch for index in walking]
    assert min(leg_pitches) < -0.5 * LEG_SWING_RAD and max(leg_pitches) > 0.5 * LEG_SWING_RAD


def test_toy_command_writes_an_articulated_sequence(tmp_path):
    from ggd_flow.cli import main
    from ggd_flow.io.toy_writer import read_stamp

    assert main(["toy", str(tmp_path / "art"), "--seed", "1", "--frames", "2", "--size", "24x32", "--movers", "1",
                 "--articulated"]) == 0
    assert read_stamp(tmp_path / "art")["config"]["articulated"] is True
    assert main(["toy", str(tmp_path / "rigid"), "--frames", "2", "--size", "24x32"]) == 0
    assert read_stamp(tmp_path / "rigid")["config"]["articulated"] is False
