"""benchmarks/cv_decoding.py (thresholds and ensembles under the protocol) and gmm_quality.py's learning-curve
subset and fold choice: hysteresis, the stage's finish of a decoded mask, the oracles, the averaged GMM stream."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from cv_decoding import averaged_logits, decoding_scores, hysteresis, stage_decision  # noqa: E402
from gmm_quality import add_fold_model_arguments, chosen_folds, evenly_spaced, fold_checkpoint, fold_model_setup, per_sequence_file  # noqa: E402
from ggd_flow.motion.gmm import GMM, GMMConfig, stream_logits  # noqa: E402
from ggd_flow.motion.infer import decode_logits, predict_sequence  # noqa: E402

TINY = GMMConfig(feature_dim=6, cue_channels=2, queue_length=3, model_dim=8, heads=2, ffn_hidden=8, dropout=0.0)


def test_hysteresis_keeps_weak_regions_joined_to_a_strong_pixel():
    prob = np.zeros((8, 12), np.float32)
    prob[1:4, 1:5] = 0.4  # weak region holding one strong pixel: kept whole
    prob[2, 2] = 0.9
    prob[5:7, 7:11] = 0.4  # weak region alone: dropped
    mask = hysteresis(prob, high=0.8, low=0.3)
    assert mask[1:4, 1:5].all() and not mask[5:7, 7:11].any() and mask.sum() == 12
    assert (hysteresis(prob, 0.8, 0.8) == (prob > 0.8)).all()  # equal thresholds: the plain threshold
    with pytest.raises(AssertionError, match="must not exceed"):
        hysteresis(prob, 0.3, 0.8)


def test_stage_decision_dilates_keeps_supported_regions_and_empties_static_frames():
    raw = np.zeros((10, 10), bool)
    raw[2, 2] = raw[7, 7] = True
    support = np.zeros_like(raw)
    support[1:4, 1:4] = True
    mask = stage_decision(raw, raw.shape, support, 1)
    assert mask[1:4, 2].all() and not mask[6:9, 7].any()  # the region outside the support is gone
    assert not stage_decision(None, raw.shape, support, 1).any()
    assert stage_decision(raw, raw.shape, None, 0).sum() == 2


def test_the_oracles_bound_every_decoding():
    rng = np.random.default_rng(0)
    truth = np.zeros((4, 16, 16), bool)
    truth[:, 4:10, 5:12] = True
    prob = np.clip(0.35 * truth + 0.1 + 0.5 * rng.random(truth.shape), 0, 1).astype(np.float32)
    scores = decoding_scores(prob, None, truth, 0)
    assert {name: value.shape for name, value in scores.items()} == {name: (4, 2) for name in scores}
    per_frame, per_sequence = scores["oracle per frame"][:, 0], scores["oracle per sequence"][:, 0]
    assert (per_frame >= per_sequence - 1e-12).all()
    for fixed in ("fixed 0.5", "fixed 0.3"):  # thresholds on the oracles' grid: neither oracle does worse
        assert scores[fixed][:, 0].mean() <= per_sequence.mean() + 1e-12
        assert (scores[fixed][:, 0] <= per_frame + 1e-12).all()
    assert scores["Otsu (stage)"][:, 0].mean() > 0.3  # the rules decode something on an easy map


def test_an_ensemble_of_one_is_the_gmm_and_two_average_their_logits():
    torch.manual_seed(0)
    models = [GMM(TINY).eval(), GMM(TINY).eval()]
    features = torch.randn(5, 4, 5, TINY.feature_dim).numpy()
    cues = torch.randn(5, 4, 5, TINY.cue_channels).numpy()
    alone = [logits.clone() for logits in stream_logits(models[0], features, cues)]
    assert all(torch.equal(a, b) for a, b in zip(averaged_logits(models[:1], features, cues, "zeros"), alone))
    other = list(stream_logits(models[1], features, cues))
    for mean, a, b in zip(averaged_logits(models, iter(features), iter(cues), "zeros"), alone, other):
        torch.testing.assert_close(mean, (a + b) / 2)
    direct = [p.prob for p in predict_sequence(models[0], features, cues, (8, 10), 1)]
    decoded = [p.prob for p in decode_logits(stream_logits(models[0], features, cues), (8, 10), 1)]
    assert all(np.array_equal(a, b) for a, b in zip(direct, decoded))


def test_evenly_spaced_training_subset():
    names = tuple(f"s{i}" for i in range(10))
    assert evenly_spaced(names, None) == names
    assert evenly_spaced(names, 5) == ("s0", "s2", "s4", "s6", "s8")
    assert evenly_spaced(names, 10) == names
    for count in (0, 11):
        with pytest.raises(ValueError, match="keep 1 to 10"):
            evenly_spaced(names, count)


def test_only_folds_picks_fold_indices_and_refuses_unknown_ones():
    assert chosen_folds(7, None) == list(range(7))
    assert chosen_folds(7, [4, 0, 4]) == [0, 4]
    for wrong in ([7], [-1], []):
        with pytest.raises(ValueError, match="run from 0 to 6"):
            chosen_folds(7, wrong)
    # a run over some folds never overwrites the table of a run over all of them in the same --out
    assert per_sequence_file(7, None) == per_sequence_file(7, list(range(7))) == "cv_per_sequence.parquet"
    assert per_sequence_file(7, [6, 2]) == "cv_per_sequence_folds-2-6.parquet"


def test_a_missing_fold_checkpoint_names_the_run_that_makes_it(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    add_fold_model_arguments(parser)
    args = parser.parse_args(["--data-dir", str(tmp_path), "--cv-dir", str(tmp_path / "cv")])
    with pytest.raises(SystemExit):
        fold_checkpoint(args, parser, 3)
    message = capsys.readouterr().err
    assert "gmm__default__fold3.pt is missing" in message and "gmm_quality.py --folds 7 --out" in message
    (tmp_path / "cv").mkdir()
    torch.save({"step": 5}, tmp_path / "cv" / "gmm__default__fold3.pt")
    path, checkpoint = fold_checkpoint(args, parser, 3)
    assert path.name == "gmm__default__fold3.pt" and checkpoint == {"step": 5}


def test_params_set_the_masks_settings_the_fold_models_are_scored_with(tmp_path, monkeypatch):
    monkeypatch.chdir(Path(__file__).resolve().parents[1])  # the benchmarks read catalog.yaml from the project root
    parser = argparse.ArgumentParser()
    add_fold_model_arguments(parser)
    base = ["--data-dir", str(tmp_path), "--cv-dir", str(tmp_path / "cv")]
    _, defaults = fold_model_setup(parser.parse_args(base))
    _, changed = fold_model_setup(parser.parse_args([*base, "--params", "masks.dilation_radius=3", "masks.refiner_reach=null"]))
    assert defaults.dilation_radius == 1 and defaults.refiner_reach == 7
    assert changed.dilation_radius == 3 and changed.refiner_reach is None
