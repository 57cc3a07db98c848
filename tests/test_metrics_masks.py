"""DAVIS J and F on hand-made masks with known answers (ggd_flow.metrics.masks)."""

from __future__ import annotations


import cv2
import numpy as np
import pandas as pd
import pytest
from scipy.ndimage import distance_transform_edt
from skimage.morphology import disk as skimage_disk

from ggd_flow.metrics.masks import (
    BOUNDARY_THRESHOLD,
    FRAME_COLUMNS,
    boundary_f_measure,
    boundary_precision_recall,
    boundary_tolerance,
    dilate,
    disk,
    jaccard,
    mask_boundary,
    sequence_scores,
    summarise_mask_metrics,
)
from conftest import SHARED

DAVIS = SHARED / "data" / "davis2016"


def square(shape=(40, 50), top=10, left=10, size=12) -> np.ndarray:
    mask = np.zeros(shape, bool)
    mask[top : top + size, left : left + size] = True
    return mask


def test_jaccard_known_values():
    a = square(size=10)  # 100 px
    b = square(left=15, size=10)  # overlaps a in 10 x 5 = 50 px
    assert jaccard(a, b) == pytest.approx(50 / 150)
    assert jaccard(a, a) == 1.0
    empty = np.zeros_like(a)
    assert jaccard(empty, empty) == 1.0
    assert jaccard(a, empty) == 0.0 and jaccard(empty, a) == 0.0
    with pytest.raises(ValueError, match="same size"):
        jaccard(a, a[:10])


def test_boundary_is_seg2bmap():
    mask = np.zeros((6, 6), bool)
    mask[1:4, 1:4] = True
    expected = np.zeros((6, 6), bool)
    expected[0:4, 0:4] = True  # every 2x2 window (top-left r, c) that straddles the edge
    expected[1:3, 1:3] = False  # windows wholly inside the square
    np.testing.assert_array_equal(mask_boundary(mask), expected)
    # Edge rules: a full mask has no boundary; a full last row is a boundary only where it changes.
    assert not mask_boundary(np.ones((5, 5), bool)).any()


def test_boundary_tolerance():
    assert BOUNDARY_THRESHOLD == 0.008  # DAVIS 2016's bound_th
    assert boundary_tolerance((480, 854)) == 8  # ceil(0.008 * 979.6)
    assert boundary_tolerance((180, 320)) == 3
    assert boundary_tolerance((180, 320), bound_th=5) == 5


def test_f_measure_known_values():
    a = square()
    empty = np.zeros_like(a)
    assert boundary_f_measure(a, a) == 1.0
    assert boundary_f_measure(empty, empty) == 1.0
    assert boundary_precision_recall(a, empty) == (0.0, 1.0)
    assert boundary_precision_recall(empty, a) == (1.0, 0.0)
    assert boundary_f_measure(a, empty) == 0.0
    # A 1-pixel shift is within a 1-pixel tolerance; a far-away square matches nothing.
    assert boundary_f_measure(a, square(left=11), bound_th=1) == 1.0
    assert boundary_f_measure(a, square(left=30, size=8), bound_th=2) == 0.0


def reference_precision_recall(pred, gt, radius):
    """Brute force: a boundary pixel matches when the other boundary is within Euclidean distance radius."""
    pred_b, gt_b = mask_boundary(pred), mask_boundary(gt)
    to_gt = distance_transform_edt(~gt_b)
    to_pred = distance_transform_edt(~pred_b)
    return (to_gt[pred_b] <= radius).mean(), (to_pred[gt_b] <= radius).mean()


@pytest.mark.parametrize("seed", range(4))
def test_f_measure_matches_a_distance_transform_reference(seed):
    rng = np.random.default_rng(seed)
    blobs = [cv2.GaussianBlur(rng.standard_normal((60, 70)), (0, 0), 4) > 0.05 for _ in range(2)]
    radius = 1 + seed
    precision, recall = boundary_precision_recall(blobs[0], blobs[1], bound_th=radius)
    ref_precision, ref_recall = reference_precision_recall(blobs[0], blobs[1], radius)
    assert precision == pytest.approx(ref_precision) and recall == pytest.approx(ref_recall)
    expected_f = 2 * ref_precision * ref_recall / (ref_precision + ref_recall)
    assert boundary_f_measure(blobs[0], blobs[1], bound_th=radius) == pytest.approx(expected_f)


def test_sequence_scores_table_and_recalls():
    gt = square()
    preds = [gt, np.zeros_like(gt), square(left=11)]
    table, summary = sequence_scores(preds, [gt, gt, gt], indices=[3, 4, 5])
    assert list(table.columns) == list(FRAME_COLUMNS)
    assert table["index"].tolist() == [3, 4, 5] and table["index"].dtype == np.int64
    j_shift = jaccard(square(left=11), gt)
    np.testing.assert_allclose(table["J"], [1.0, 0.0, j_shift])
    assert table["gt_fraction"].iloc[0] == pytest.approx(144 / 2000) and table["pred_fraction"].iloc[1] == 0.0
    assert summary["frames"] == 3
    assert summary["J_mean"] == pytest.approx((1.0 + j_shift) / 3)
    assert summary["J_recall"] == pytest.approx(2 / 3)  # j_shift = 132/156 > 0.5
    with pytest.raises(ValueError, match="differ in number"):
        sequence_scores([gt], [gt, gt])
    with pytest.raises(ValueError, match="differ in number"):
        sequence_scores([gt], [gt], indices=[0, 1])
    empty_table, empty_summary = sequence_scores([], [])
    assert list(empty_table.columns) == list(FRAME_COLUMNS) and len(empty_table) == 0
    assert empty_summary["frames"] == 0 and np.isnan(empty_summary["J_mean"])


def test_summarise_mask_metrics_averages_sequences():
    gt = square()
    good, _ = sequence_scores([gt, gt], [gt, gt])
    bad, _ = sequence_scores([np.zeros_like(gt)], [gt])
    none, _ = sequence_scores([], [])
    summary = summarise_mask_metrics({"b": bad, "a": good, "c": none})
    assert summary["sequence"].tolist() == ["a", "b", "c", "overall"]
    overall = summary.set_index("sequence").loc["overall"]
    assert overall["J_mean"] == pytest.approx(0.5)  # mean of sequence means, not of frames
    assert overall["frames"] == 3
    assert isinstance(summary, pd.DataFrame)


@pytest.mark.skipif(not DAVIS.exists(), reason="../shared/data/davis2016 not available")
def test_davis_annotation_against_itself_and_an_eroded_copy():
    gt = cv2.imread(str(DAVIS / "Annotations" / "480p" / "blackswan" / "00000.png"), cv2.IMREAD_GRAYSCALE) > 127
    assert jaccard(gt, gt) == 1.0 and boundary_f_measure(gt, gt) == 1.0
    eroded = cv2.erode(gt.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert 0.8 < jaccard(eroded, gt) < 1.0
    # A 2-pixel erosion is within the 8-pixel tolerance at 480p (thin parts it deletes excepted),
    # but not within 1 pixel.
    assert boundary_f_measure(eroded, gt) > 0.95
    assert boundary_f_measure(eroded, gt, bound_th=1) < 0.5


def test_disk_matches_skimage_and_dilation_radius():
    for radius in range(5):
        np.testing.assert_array_equal(disk(radius), skimage_disk(radius))
    point = np.zeros((11, 11), bool)
    point[5, 5] = True
    assert dilate(point, 0).sum() == 1
    grown = dilate(point, 2)
    assert grown.sum() == 13 and grown[5, 7] and grown[6, 6] and not grown[7, 7]


def test_metrics_import_no_algorithm_package():
    """One direction only: motion scores with metrics (and dilates with its disk), metrics imports no motion."""
    import ast

    from conftest import ROOT

    for path in (ROOT / "ggd_flow" / "metrics").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not any(n.startswith(("ggd_flow.motion", "ggd_flow.tracking", "ggd_flow.features")) for n in names), (path, names)
