"""umeyama_alignment: exact recovery of known Sim(3)/SE(3) transforms, reflections, degenerate input."""

from __future__ import annotations

import numpy as np
import pytest

from ggd_flow.geometry import quat_to_rotation, umeyama_alignment


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    quat = rng.normal(size=4)
    return quat_to_rotation(quat / np.linalg.norm(quat))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_a_known_sim3(seed):
    rng = np.random.default_rng(seed)
    source = rng.normal(size=(50, 3)) * 2.0
    rotation, translation, scale = random_rotation(rng), rng.normal(size=3) * 5.0, float(rng.uniform(0.2, 4.0))
    target = scale * source @ rotation.T + translation
    got_r, got_t, got_s = umeyama_alignment(source, target, with_scale=True)
    np.testing.assert_allclose(got_r, rotation, atol=1e-10)
    np.testing.assert_allclose(got_t, translation, atol=1e-9)
    assert got_s == pytest.approx(scale, rel=1e-10)
    np.testing.assert_allclose(got_s * source @ got_r.T + got_t, target, atol=1e-9)


@pytest.mark.parametrize("seed", [3, 4])
def test_recovers_a_known_se3_with_unit_scale(seed):
    rng = np.random.default_rng(seed)
    source = rng.uniform(-3, 3, size=(20, 3))
    rotation, translation = random_rotation(rng), rng.normal(size=3)
    target = source @ rotation.T + translation
    got_r, got_t, got_s = umeyama_alignment(source, target, with_scale=False)
    assert got_s == 1.0
    np.testing.assert_allclose(got_r, rotation, atol=1e-10)
    np.testing.assert_allclose(got_t, translation, atol=1e-10)


def test_three_points_suffice():
    source = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    rotation = quat_to_rotation(np.array([0.1, -0.3, 0.2, 0.9]))
    target = 0.5 * source @ rotation.T + np.array([1.0, 2.0, 3.0])
    got_r, got_t, got_s = umeyama_alignment(source, target, with_scale=True)
    np.testing.assert_allclose(got_r, rotation, atol=1e-10)
    assert got_s == pytest.approx(0.5)


def test_mirrored_target_still_gives_a_proper_rotation():
    """The best orthogonal fit of a mirror image is a reflection; Umeyama's fix keeps det(R) = +1."""
    rng = np.random.default_rng(5)
    source = rng.normal(size=(30, 3)) * np.array([3.0, 2.0, 1.0])
    mirror = np.diag([1.0, 1.0, -1.0])
    target = source @ mirror.T
    rotation, _, scale = umeyama_alignment(source, target, with_scale=True)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    # The unconstrained optimum (det -1) would be the mirror itself; the proper one must differ.
    assert not np.allclose(rotation, mirror)
    assert 0.0 < scale < 1.0  # the flipped axis cannot be matched, so the fitted scale shrinks


def test_planar_mirror_is_solved_by_a_rotation():
    """Points in a plane: a reflection across that plane equals a proper rotation of the points."""
    rng = np.random.default_rng(6)
    source = np.column_stack([rng.normal(size=(12, 2)), np.zeros(12)])
    target = source * np.array([1.0, -1.0, 1.0])  # mirror y within the plane z = 0
    rotation, translation, scale = umeyama_alignment(source, target, with_scale=True)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(scale * source @ rotation.T + translation, target, atol=1e-10)


def test_too_few_or_degenerate_points_raise():
    with pytest.raises(ValueError, match="at least 3"):
        umeyama_alignment(np.zeros((2, 3)), np.zeros((2, 3)), with_scale=True)
    with pytest.raises(ValueError, match="identical"):
        umeyama_alignment(np.ones((5, 3)), np.random.default_rng(0).normal(size=(5, 3)), with_scale=False)
    line = np.outer(np.arange(6.0), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="collinear"):
        umeyama_alignment(line, line + 1.0, with_scale=True)
