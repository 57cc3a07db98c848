"""benchmarks/masks_start.py: which toy frames count as paused (a mover in view stands still), and the
per-frame scores."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from ggd_flow.errors import CatalogError  # noqa: E402
from ggd_flow.metrics.masks import boundary_f_measure, jaccard  # noqa: E402
from ggd_flow.motion.infer import FramePrediction  # noqa: E402
from masks_start import frame_rows, paused_frames, variant_config  # noqa: E402


def test_a_frame_is_paused_when_a_visible_mover_stands_still(tmp_path):
    csv = tmp_path / "movers.csv"
    csv.write_text(
        "frame,timestamp,mover,moving,speed_mps,visible_pixels,x,y,z,yaw_rad\n"
        "0,0.0,0,1,0.7,100,0,0,0,0\n0,0.0,1,0,0.0,0,0,0,0,0\n"  # frame 0: the standing mover is out of view
        "1,0.1,0,0,0.0,80,0,0,0,0\n1,0.1,1,1,0.7,50,0,0,0,0\n"  # frame 1: one in view stands still
        "2,0.2,0,1,0.7,90,0,0,0,0\n2,0.2,1,1,0.7,40,0,0,0,0\n"
        "3,0.3,0,0,0.0,70,0,0,0,0\n")  # frame 3 is beyond the scored frames below
    np.testing.assert_array_equal(paused_frames(csv, 3), [False, True, False])
    assert paused_frames(tmp_path / "absent.csv", 3) is None  # not a toy sequence


def test_frame_rows_score_j_f_and_false_positives_per_frame():
    truth = np.zeros((2, 20, 20), bool)
    truth[:, 5:15, 5:15] = True
    mask = np.zeros((20, 20), bool)
    mask[6:16, 5:15] = True  # one row off
    prob = mask.astype(np.float32)
    rows = frame_rows([FramePrediction(prob, mask), FramePrediction(prob * 0, mask & False)], truth)
    assert rows[0]["J"] == jaccard(mask, truth[0]) and rows[0]["F"] == boundary_f_measure(mask, truth[0])
    assert rows[0]["FP"] == 10 / 400 and rows[1]["J"] == 0.0 and rows[1]["F"] == 0.0 and rows[1]["empty"]
    assert "J" not in frame_rows([FramePrediction(prob, mask)], None)[0]  # a static scene: no truth


def test_a_variant_sets_every_masks_key_the_dilation_radius_included():
    catalog_masks = {"model": "shipped", "dilation_radius": 1, "queue_padding": "first", "refiner_reach": 7}
    name, config = variant_config(catalog_masks, "wide:dilation_radius=3,refiner_reach=null")
    assert name == "wide" and config.dilation_radius == 3 and config.refiner_reach is None
    assert config.queue_padding == "first" and config.inference_options().refiner_reach is None
    assert variant_config(catalog_masks, "default:")[1].dilation_radius == 1
    with pytest.raises(CatalogError, match="dilation_radus"):
        variant_config(catalog_masks, "typo:dilation_radus=0")
