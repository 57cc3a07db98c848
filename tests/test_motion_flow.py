"""Dense flow, ego-motion residual and the pooled motion cue (ggd_flow.motion.flow)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.features.grid import patch_grid_shape
from ggd_flow.motion.flow import (
    EgoMotionFit,
    FlowConfig,
    FlowEstimator,
    across_epipolar_lines,
    cue_scale,
    ego_motion_residual,
    epipolar_directions,
    fit_ego_motion,
    motion_cue,
    motion_frames,
    pool_to_grid,
    pool_to_grid_reference,
    residual_flow,
    to_gray,
)
from conftest import SHARED

DAVIS = SHARED / "data" / "davis2016"


def texture(shape: tuple[int, int], seed: int) -> np.ndarray:
    """Smooth random grey texture ``[H, W] uint8`` with structure at several scales (trackable by DIS)."""
    rng = np.random.default_rng(seed)
    image = np.zeros(shape, np.float32)
    for sigma in (1.5, 4.0, 10.0):
        image += cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), sigma) * sigma
    image = (image - image.min()) / (image.max() - image.min())
    return (255 * image).astype(np.uint8)


def homography_scene(move: tuple[int, int] = (6, 3)):
    """A static textured background under a known global homography, and a textured 48x48 patch
    that translates by ``move`` on top of it. Returns (frame t-1, frame t, H, patch mask at t-1)."""
    height, width = 240, 320
    background = texture((height, width), seed=1)
    angle = np.deg2rad(1.0)
    homography = np.array(
        [[1.01 * np.cos(angle), -np.sin(angle), 2.0], [np.sin(angle), 1.01 * np.cos(angle), 1.0], [1e-5, 0.0, 1.0]]
    )
    warped = cv2.warpPerspective(background, homography, (width, height), borderMode=cv2.BORDER_REFLECT)
    patch = texture((48, 48), seed=2)
    top, left = 96, 136
    previous, current = background.copy(), warped.copy()
    previous[top : top + 48, left : left + 48] = patch
    current[top + move[1] : top + move[1] + 48, left + move[0] : left + move[0] + 48] = patch
    mask = np.zeros((height, width), bool)
    mask[top : top + 48, left : left + 48] = True
    return previous, current, homography, mask


def test_config_validation_names_the_key():
    with pytest.raises(CatalogError, match="flow.dis_preset"):
        FlowConfig(dis_preset="slow")
    with pytest.raises(CatalogError, match="flow.ego_motion"):
        FlowConfig(ego_motion="affine")
    with pytest.raises(CatalogError, match="sample_step"):
        FlowConfig(sample_step=0)
    with pytest.raises(CatalogError, match="unknown key\\(s\\) \\['presett'\\] in params.flow"):
        FlowConfig.from_params({"presett": "fast"})
    assert FlowConfig.from_params({"dis_preset": "fast"}).dis_preset == "fast"
    with pytest.raises(CatalogError, match="flow.dis_finest_scale"):
        FlowConfig(dis_finest_scale=-1)
    with pytest.raises(CatalogError, match="flow.dis_patch_stride"):
        FlowConfig(dis_patch_size=6, dis_patch_stride=7)
    assert FlowConfig(dis_patch_size=None, dis_patch_stride=10).dis_patch_stride == 10  # medium's patch is 12
    assert FlowConfig.from_params({"dis_finest_scale": None}).dis_finest_scale is None


def test_dis_settings_reach_opencv_and_none_keeps_the_preset():
    previous, current, _, _ = homography_scene()
    preset = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM).calc(previous, current, None)
    np.testing.assert_array_equal(FlowEstimator("medium")(previous, current), preset)
    opencv = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    opencv.setFinestScale(0)
    opencv.setPatchSize(6)
    opencv.setPatchStride(3)
    tuned = opencv.calc(previous, current, None)
    np.testing.assert_array_equal(FlowEstimator.from_config(FlowConfig())(previous, current), tuned)
    assert np.abs(tuned - preset).max() > 0.01  # the defaults are not the preset's
    frames = [np.repeat(frame[..., None], 3, axis=2) for frame in (previous, current)]
    streamed = list(motion_frames(iter(frames), FlowConfig()))
    np.testing.assert_array_equal(streamed[1].flow, tuned)


def test_flow_estimator_shape_dtype_and_wrong_input():
    previous, current, _, _ = homography_scene()
    flow = FlowEstimator("ultrafast")(previous, current)
    assert flow.shape == (240, 320, 2) and flow.dtype == np.float32
    with pytest.raises(AssertionError, match="one size"):
        FlowEstimator("ultrafast")(previous, current[:100])
    with pytest.raises(CatalogError, match="preset"):
        FlowEstimator("turbo")
    with pytest.raises(AssertionError, match="uint8 RGB"):
        to_gray(previous)


@pytest.mark.parametrize("shape,patch", [((240, 320, 2), 14), ((101, 130, 3), 14), ((50, 64, 1), 8), ((28, 42, 2), 14)])
def test_pool_to_grid_matches_reference_and_feature_grid(shape, patch):
    rng = np.random.default_rng(0)
    x = rng.standard_normal(shape).astype(np.float32)
    pooled = pool_to_grid(x, patch)
    assert pooled.shape == patch_grid_shape(shape[:2], patch) + (shape[2],)
    assert pooled.dtype == np.float32
    np.testing.assert_allclose(pooled, pool_to_grid_reference(x, patch), rtol=1e-5, atol=1e-6)
    constant = np.full(shape, 2.5, np.float32)
    np.testing.assert_allclose(pool_to_grid(constant, patch), 2.5, rtol=1e-6)


def test_pool_to_grid_without_resize_is_a_patch_mean():
    x = np.arange(28 * 28, dtype=np.float32).reshape(28, 28, 1)
    pooled = pool_to_grid(x, 14)
    assert pooled[0, 0, 0] == pytest.approx(x[:14, :14].mean())
    assert pooled[1, 1, 0] == pytest.approx(x[14:, 14:].mean())


def test_known_homography_is_recovered_and_the_mover_stands_out():
    previous, current, homography, mask = homography_scene(move=(6, 3))
    flow = FlowEstimator("medium")(previous, current)
    residual, fit = ego_motion_residual(flow, FlowConfig(ego_motion="homography"))
    assert fit.model == "homography" and fit.inlier_fraction > 0.7
    # The fitted model moves pixels where the true one does (away from the image border).
    probe = np.array([[60.0, 60.0, 1.0], [260.0, 60.0, 1.0], [160.0, 200.0, 1.0]])
    fitted, true = probe @ fit.matrix.T, probe @ homography.T
    np.testing.assert_allclose(fitted[:, :2] / fitted[:, 2:], true[:, :2] / true[:, 2:], atol=0.3)
    magnitude = np.linalg.norm(residual, axis=-1)
    core = np.zeros_like(mask)
    core[104:136, 144:176] = True  # patch interior, clear of the occlusion boundary
    far = np.ones_like(mask)
    far[70:170, 110:210] = False
    far[:10], far[-10:], far[:, :10], far[:, -10:] = False, False, False, False
    assert np.median(magnitude[core]) > 4.0
    assert np.median(magnitude[far]) < 0.3
    cue = motion_cue(residual)
    assert cue.shape == patch_grid_shape((240, 320)) + (2,)
    cue_norm = np.linalg.norm(cue, axis=-1)
    assert cue_norm[8, 11] > 4.0 / cue_scale((240, 320))  # a patch inside the mover
    assert np.median(cue_norm) < 0.1


def test_fundamental_residual_is_the_distance_to_the_epipolar_line():
    rng = np.random.default_rng(3)
    fundamental = rng.standard_normal((3, 3))
    flow = rng.standard_normal((6, 7, 2)).astype(np.float32) * 3
    residual = residual_flow(flow, EgoMotionFit("fundamental", fundamental, 1.0))
    for y, x in [(0, 0), (2, 5), (5, 6)]:
        line = fundamental @ np.array([x, y, 1.0])
        target = np.array([x, y]) + flow[y, x]
        distance = (line[:2] @ target + line[2]) / np.linalg.norm(line[:2])
        assert np.linalg.norm(residual[y, x]) == pytest.approx(abs(distance), rel=1e-4)
        # The residual is perpendicular to the line and takes the target onto it.
        back = target - residual[y, x]
        assert line[:2] @ back + line[2] == pytest.approx(0.0, abs=1e-3 * np.linalg.norm(line))


def translation_flow(translation: tuple[float, float, float], mover_flow: tuple[float, float] = (0.0, 0.0)):
    """Exact flow ``[240, 320, 2]`` of a camera translating by ``translation`` (metres, camera frame) in
    front of a wall at 5 m with two boxes at 2 and 2.5 m (static, off the wall's plane, on either side
    of the epipole) and a patch that adds ``mover_flow`` pixels to its own flow. Returns (flow, boxes
    mask, mover mask, epipole in pixels)."""
    height, width, focal = 240, 320, 280.0
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    depth = np.full((height, width), 5.0)
    box = np.zeros((height, width), bool)
    box[150:220, 30:130] = True
    depth[box] = 2.0
    box[20:80, 20:100] = True
    depth[20:80, 20:100] = 2.5
    mover = np.zeros((height, width), bool)
    mover[150:210, 230:290] = True
    tx, ty, tz = translation
    # A point (X, Y, Z) moves to (X - tx, Y - ty, Z - tz) in the camera: project it.
    x_cam, y_cam = (xs - width / 2) / focal * depth, (ys - height / 2) / focal * depth
    new_depth = depth - tz
    flow = np.stack([focal * (x_cam - tx) / new_depth + width / 2 - xs, focal * (y_cam - ty) / new_depth + height / 2 - ys], -1)
    flow[mover] += mover_flow
    epipole = np.array([focal * tx / tz + width / 2, focal * ty / tz + height / 2]) if tz else None
    return flow.astype(np.float32), box, mover, epipole


def test_plane_parallax_finds_the_epipole_and_explains_off_plane_static_points():
    # The camera moves forward and a little sideways: the epipole is inside the image.
    flow, box, mover, epipole = translation_flow((0.03, 0.01, 0.15), mover_flow=(3.0, -3.0))
    residual, fit = ego_motion_residual(flow, FlowConfig(ego_motion="plane_parallax"))
    assert fit.model == "plane_parallax" and fit.epipole.shape == (3,)
    np.testing.assert_allclose(fit.epipole[:2] / fit.epipole[2], epipole, atol=3.0)
    homography_residual, _ = ego_motion_residual(flow, FlowConfig(ego_motion="homography"))
    magnitude, homography_magnitude = np.linalg.norm(residual, axis=-1), np.linalg.norm(homography_residual, axis=-1)
    # The box's parallax is large after the wall's homography and gone across the epipolar lines.
    assert np.median(homography_magnitude[box]) > 3.0 and np.median(magnitude[box]) < 0.1
    assert np.median(magnitude[~box & ~mover]) < 0.1
    # The mover moves across its epipolar lines (they run diagonally down-right there): its motion stays.
    assert np.median(magnitude[mover]) > 2.0


def test_plane_parallax_falls_back_to_the_homography():
    config = FlowConfig(ego_motion="plane_parallax")
    # Sideways camera: the epipole is at infinity, where a translating mover would fit as well.
    flow, _, _, _ = translation_flow((0.1, 0.0, 0.0))
    fit = fit_ego_motion(flow, config)
    assert fit.model == "homography" and fit.epipole is None
    residual, _ = ego_motion_residual(flow, config)
    np.testing.assert_array_equal(residual, ego_motion_residual(flow, FlowConfig(ego_motion="homography"))[0])
    # One plane and nothing off it: no parallax to explain.
    yy, xx = np.mgrid[0:240, 0:320].astype(np.float32)
    planar = np.stack([0.02 * xx + 1.0, 0.01 * yy - 0.5], -1).astype(np.float32)
    assert fit_ego_motion(planar, config).model == "homography"


def test_plane_parallax_fit_is_deterministic():
    flow, _, _, _ = translation_flow((0.02, -0.01, 0.12), mover_flow=(4.0, 0.0))
    config = FlowConfig(ego_motion="plane_parallax")
    first, second = fit_ego_motion(flow, config), fit_ego_motion(flow, config)
    np.testing.assert_array_equal(first.epipole, second.epipole)


def test_across_epipolar_lines_keeps_the_perpendicular_part():
    points = np.array([[10.0, 0.0], [0.0, 5.0], [3.0, 4.0]])
    finite = np.array([0.0, 0.0, 1.0])  # the origin
    directions = epipolar_directions(points, finite)
    np.testing.assert_allclose(directions, points / np.linalg.norm(points, axis=1, keepdims=True))
    residual = np.array([[2.0, 1.0], [1.0, -3.0], [4.0, -3.0]])
    np.testing.assert_allclose(across_epipolar_lines(residual, directions), [[0.0, 1.0], [1.0, 0.0], [4.0, -3.0]], atol=1e-12)
    at_infinity = np.array([1.0, 0.0, 0.0])  # horizontal lines everywhere
    np.testing.assert_allclose(across_epipolar_lines(residual, epipolar_directions(points, at_infinity)),
                               [[0.0, 1.0], [0.0, -3.0], [0.0, -3.0]], atol=1e-12)


def test_none_model_and_failed_fit_leave_the_flow():
    flow = np.random.default_rng(0).standard_normal((40, 50, 2)).astype(np.float32)
    residual, fit = ego_motion_residual(flow, FlowConfig(ego_motion="none"))
    assert fit.model == "none"
    np.testing.assert_allclose(residual, flow, atol=1e-6)
    tiny = np.zeros((10, 10, 2), np.float32)  # too few correspondences for RANSAC
    assert ego_motion_residual(tiny, FlowConfig(sample_step=8))[1].model == "none"


def test_motion_frames_stream_frame0_and_determinism():
    previous, current, _, _ = homography_scene()
    rgb = [np.repeat(image[..., None], 3, axis=2) for image in (previous, current, previous)]
    config = FlowConfig(dis_preset="fast")
    first = list(motion_frames(iter(rgb), config))
    second = list(motion_frames(iter(rgb), config))
    assert [frame.valid for frame in first] == [False, True, True]
    assert not first[0].flow.any() and not first[0].residual.any() and not first[0].cue.any()
    grid = patch_grid_shape((240, 320))
    for frame in first:
        assert frame.flow.shape == frame.residual.shape == (240, 320, 2)
        assert frame.cue.shape == grid + (2,) and frame.cue.dtype == np.float32
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a.residual, b.residual)
    assert [frame.ego_motion for frame in first] == ["none", "homography", "homography"]
    # A planar scene has no parallax: plane plus parallax reports (and removes) the homography alone.
    parallax = list(motion_frames(iter(rgb), replace(config, ego_motion="plane_parallax")))
    assert [frame.ego_motion for frame in parallax] == ["none", "homography", "homography"]
    np.testing.assert_array_equal(parallax[1].residual, first[1].residual)


def test_motion_frames_bad_frames_name_the_frame():
    good = np.zeros((60, 80, 3), np.uint8)
    with pytest.raises(InputDataError, match="frame 1 is") as error:
        list(motion_frames([good, good[..., 0]]))
    assert error.value.frame == 1
    with pytest.raises(InputDataError, match="frame 2 is 50x80 but frame 1 is 60x80"):
        list(motion_frames([good, good, good[:50]]))


@pytest.mark.skipif(not DAVIS.exists(), reason="../shared/data/davis2016 not available")
def test_davis_residual_is_larger_on_the_moving_object():
    def load(index: int):
        image = cv2.imread(str(DAVIS / "JPEGImages" / "480p" / "camel" / f"{index:05d}.jpg"))
        gt = cv2.imread(str(DAVIS / "Annotations" / "480p" / "camel" / f"{index:05d}.png"), cv2.IMREAD_GRAYSCALE)
        return (
            cv2.resize(image[..., ::-1], (320, 180), interpolation=cv2.INTER_AREA),
            cv2.resize(gt, (320, 180), interpolation=cv2.INTER_NEAREST) > 127,
        )

    (frame0, _), (frame1, gt1) = load(10), load(11)
    frames = list(motion_frames([frame0, frame1]))
    magnitude = np.linalg.norm(frames[1].residual, axis=-1)
    assert np.median(magnitude[gt1]) > 3 * np.median(magnitude[~gt1])


def test_flow_and_mask_eval_stages_through_the_engine(tmp_path):
    """flow -> (classical-baseline masks) -> mask_eval on a synthetic two-sequence catalog."""
    import pyarrow.parquet as pq
    import zarr

    from ggd_flow.engine.catalog import load_catalog
    from ggd_flow.engine.datasets import create_zarr_array
    from ggd_flow.engine.runner import Pipeline
    from ggd_flow.engine.stage import Stage
    from ggd_flow.motion.postprocess import binarize, classical_motion_prob
    from stages import flow as flow_stage
    from stages import mask_eval as mask_eval_stage

    previous, current, _, mover = homography_scene()
    later = np.roll(current, 2, axis=1)

    def fake_ingest(ctx):
        frames = [np.repeat(image[..., None], 3, axis=2) for image in (previous, current, later)]
        create_zarr_array(ctx.output_path("frames"), None, (3, 240, 320, 3), "uint8")[:] = np.stack(frames)
        if ctx.seq == "with_gt":
            shifted = np.roll(np.roll(mover, 3, axis=0), 6, axis=1)
            create_zarr_array(ctx.output_path("gt_masks"), None, (3, 240, 320), "bool")[:] = np.stack([mover, shifted, shifted])
        return {"frames": 3}

    def baseline_masks(ctx):
        residual = ctx.load("flow")["residual"]
        path = ctx.output_path("masks")
        masks = create_zarr_array(path, "mask", residual.shape[:3], "bool")
        for index in range(residual.shape[0]):
            masks[index] = binarize(classical_motion_prob(np.asarray(residual[index], np.float32)), 0)
        return {}

    extra = tmp_path / "extra.yaml"
    extra.write_text(
        "sequences:\n"
        "  with_gt: {source: images, path: " + str(tmp_path) + "}\n"
        "  without_gt: {source: images, path: " + str(tmp_path) + "}\n"
    )
    project_catalog = Path(__file__).resolve().parents[1] / "catalog.yaml"
    catalog = load_catalog([project_catalog, extra], data_dir=tmp_path / "data")
    stages = {
        "ingest": Stage("ingest", "1", ("frames", "gt_masks"), fake_ingest, optional_outputs=("gt_masks",)),
        "flow": flow_stage.STAGE,
        "masks": Stage("masks", "1", ("masks",), baseline_masks, inputs=("flow",)),
        "mask_eval": mask_eval_stage.STAGE,
    }
    pipeline = Pipeline(catalog, stages)
    for seq in ("with_gt", "without_gt"):
        for stage in stages:
            pipeline.execute((stage, seq))

    group = zarr.open_group(str(catalog.dataset("flow", "with_gt").filepath), mode="r")
    assert group["flow"].shape == group["residual"].shape == (3, 240, 320, 2)
    assert group["flow"].dtype == np.float16 and group["cue"].dtype == np.float32
    assert group["cue"].shape == (3, *patch_grid_shape((240, 320)), 2)
    assert group["valid"][:].tolist() == [False, True, True]
    assert group.attrs["ego_motion"] == "homography" and group.attrs["grid"] == list(patch_grid_shape((240, 320)))

    scored = catalog.dataset("mask_metrics", "with_gt")
    table = scored.load()
    assert table.columns.tolist() == ["index", "J", "F", "pred_fraction", "gt_fraction"]
    assert table["J"].iloc[0] == 0.0  # frame 0: no flow, empty mask, non-empty truth
    assert table["J"].iloc[1] > 0.6  # the translating patch is found (0.70 with the default DIS settings)
    assert b"summary" in pq.read_schema(scored.filepath).metadata
    empty = catalog.dataset("mask_metrics", "without_gt").load()
    assert len(empty) == 0 and empty.columns.tolist() == table.columns.tolist()


def test_shipped_training_flow_overlay_restores_the_preset(tmp_path):
    """catalogs/shipped_training_flow.yaml (reproducing the shipped model) changes the flow settings only."""
    from ggd_flow.engine.catalog import load_catalog

    root = Path(__file__).resolve().parents[1]
    base = load_catalog([root / "catalog.yaml", root / "catalogs" / "davis.yaml"], data_dir=tmp_path)
    pinned = load_catalog(
        [root / "catalog.yaml", root / "catalogs" / "davis.yaml", root / "catalogs" / "shipped_training_flow.yaml"],
        data_dir=tmp_path,
    )
    config = FlowConfig.from_params(dict(pinned.params_for(None)["flow"]))
    assert (config.dis_preset, config.dis_finest_scale, config.dis_patch_size, config.dis_patch_stride) == (
        "medium", None, None, None
    )
    assert FlowConfig.from_params(dict(base.params_for(None)["flow"])) == FlowConfig(patch_size=config.patch_size)
    assert pinned.sequences == base.sequences
    assert pinned.params_for(None)["gmm"] == base.params_for(None)["gmm"]
