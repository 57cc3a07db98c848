"""gmm_train and masks stages end to end on tiny toy sequences (catalogs/ci.yaml), in process."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr

from ggd_flow.engine.catalog import load_catalog
from ggd_flow.engine.parallel import run_sequential
from ggd_flow.engine.runner import Pipeline, StepFailed
from ggd_flow.errors import CatalogError
from ggd_flow.motion.postprocess import describe_rule

ROOT = Path(__file__).resolve().parents[1]
TRAIN = [
    "gmm.train_sequences=[toy_walker_ci]",
    "gmm.val_sequences=[toy_crowd_ci]",
    "gmm.steps=12",
    "gmm.eval_every=6",
    "gmm.batch_size=2",
    "gmm.queue_length=3",
    "gmm.refiner_training.steps=8",
    "gmm.refiner_training.eval_every=4",
    "gmm.refiner_training.batch_size=2",
    "gmm.refiner_training.crop=48",
]


def pipeline(data_dir: Path, overrides: list[str]) -> Pipeline:
    return Pipeline(load_catalog([ROOT / "catalog.yaml", ROOT / "catalogs" / "ci.yaml"], overrides, data_dir))


def run(p: Pipeline, **selection) -> list:
    plan, _ = p.plan(**selection)
    run_sequential(p, plan)
    return [step.key for step in plan]


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A data dir where masks ran with a freshly trained model (masks.model=trained)."""
    data_dir = tmp_path_factory.mktemp("gmm_stages")
    steps = run(pipeline(data_dir, TRAIN + ["masks.model=trained"]), stage="masks")
    assert ("gmm_train", None) in steps and ("masks", "toy_walker_ci") in steps
    return data_dir


def test_trained_model_checkpoint_records_its_provenance(trained):
    checkpoint = torch.load(trained / "models" / "gmm" / "alike-n.pt", weights_only=True)
    assert checkpoint["backbone"] == "alike-n" and checkpoint["patch_size"] == 14
    assert checkpoint["split"] == {"train": ["toy_walker_ci"], "val": ["toy_crowd_ci"]}
    assert checkpoint["flow"] == {"preset": "medium", "dis_finest_scale": 0, "dis_patch_size": 6,
                                  "dis_patch_stride": 3, "ego_motion": "homography"}
    assert checkpoint["config"]["queue_length"] == 3 and checkpoint["cue"]["channels"] == 2
    assert "J" in checkpoint["metrics"] and "optimizer" not in checkpoint
    refiner = checkpoint["refiner"]
    assert refiner["config"]["width"] == 8 and refiner["train_config"]["crop"] == 48
    assert refiner["train_config"]["select_on"] == "JF"  # the catalog's rule reaches the stage
    assert refiner["metrics"]["JF"] == pytest.approx(max(h["val_JF"] for h in refiner["history"]))
    assert [h["step"] for h in refiner["history"]] == [0, 4, 8]
    assert refiner["history"][0]["val_J"] == pytest.approx(checkpoint["metrics"]["J"])  # step 0: the GMM alone
    assert not (trained / "models" / "gmm" / "alike-n.resume.pt").exists()


def test_killed_refiner_phase_resumes_from_the_finished_gmm(trained, tmp_path, caplog):
    """A resume file marked gmm_finished (written before the refiner phase) skips GMM training."""
    data_dir = tmp_path / "data"
    shutil.copytree(trained, data_dir)
    model_dir = data_dir / "models" / "gmm"
    checkpoint = torch.load(model_dir / "alike-n.pt", weights_only=True)
    gmm_only = {k: v for k, v in checkpoint.items() if k != "refiner"}
    torch.save({**gmm_only, "last_state_dict": gmm_only["state_dict"], "gmm_finished": True}, model_dir / "alike-n.resume.pt")
    p = pipeline(data_dir, TRAIN + ["masks.model=trained"])
    with caplog.at_level("INFO"):
        run(p, only="gmm_train", force=True)
    assert "is finished; training its refiner" in caplog.text
    again = torch.load(model_dir / "alike-n.pt", weights_only=True)
    assert again["history"] == checkpoint["history"] and "refiner" in again
    for key, value in checkpoint["state_dict"].items():
        assert torch.equal(value, again["state_dict"][key]), key
    assert not (model_dir / "alike-n.resume.pt").exists()


def test_masks_artifact_matches_frames(trained):
    frames = zarr.open(str(trained / "02_frames" / "toy_walker_ci" / "frames.zarr"), mode="r")
    masks = zarr.open_group(str(trained / "04_masks" / "toy_walker_ci.zarr"), mode="r")
    assert masks["prob"].shape == frames.shape[:3] and masks["prob"].dtype == np.float32
    assert masks["mask"].shape == frames.shape[:3] and masks["mask"].dtype == bool
    prob = masks["prob"][:].astype(np.float32)
    assert np.isfinite(prob).all() and prob.min() >= 0 and prob.max() <= 1
    attrs = dict(masks.attrs)
    assert attrs["queue_length"] == 3 and attrs["model"] == "trained" and len(attrs["model_sha256"]) == 64
    assert attrs["dilation_radius"] == 1 and attrs["causal"] is True and attrs["pixel_refiner"] is True
    assert attrs["queue_padding"] == "first" and attrs["refiner_reach"] == 7 and attrs["refiner_regions"]  # the catalog's start settings
    assert attrs["threshold_rule"] == describe_rule()  # derived from the post-processing constants


def test_second_run_is_a_noop_and_params_invalidate(trained):
    assert run(pipeline(trained, TRAIN + ["masks.model=trained"]), stage="masks") == []
    steps = run(pipeline(trained, TRAIN + ["masks.model=trained", "gmm.steps=6"]), stage="masks", seqs=["toy_walker_ci"])
    assert steps == [("gmm_train", None), ("masks", "toy_walker_ci")]


def test_unknown_keys_of_the_masks_and_gmm_blocks_are_named(tmp_path):
    """A catalog file's key the default catalog does not declare fails when the catalog loads, naming it
    (--params refuses unknown keys the same way)."""
    for block, typo, meant in (("masks", "dilation", "masks.dilation_radius"), ("gmm", "stepz", "gmm.steps")):
        overlay = tmp_path / f"typo_{block}.yaml"
        overlay.write_text(f"extend: true\nparams:\n  {block}:\n    {typo}: 3\n")
        with pytest.raises(CatalogError, match=rf"params\.{block}\.{typo} is not a parameter; did you mean '{meant}'\?"):
            load_catalog([ROOT / "catalog.yaml", ROOT / "catalogs" / "ci.yaml", overlay], TRAIN, tmp_path / "data")


def test_model_for_other_features_is_refused(trained, tmp_path):
    """Features on a 16-px grid given to a model trained on 14-px features: a clear refusal."""
    data_dir = tmp_path / "data"
    shutil.copytree(trained, data_dir)
    p = pipeline(data_dir, TRAIN + ["masks.model=trained", "features.patch_size=16"])
    for stage in ("features", "flow"):  # features and cue on the 16-px grid
        run(p, stage=stage, seqs=["toy_walker_ci"])
    with pytest.raises(StepFailed, match=r"alike-n\.pt does not fit these inputs: it was trained on a 14-pixel patch grid"):
        run(p, only="masks", seqs=["toy_walker_ci"])


def test_shipped_model_runs_on_toy_data(trained):
    shipped = ROOT / "ggd_flow" / "motion" / "weights" / "gmm_alike-n.pt"
    if not shipped.exists():
        pytest.skip("no shipped model yet")
    steps = run(pipeline(trained, ["masks.model=shipped"]), stage="masks", seqs=["toy_walker_ci"])
    assert steps == [("masks", "toy_walker_ci")]
    masks = zarr.open_group(str(trained / "04_masks" / "toy_walker_ci.zarr"), mode="r")
    assert masks.attrs["model"] == "shipped" and masks["mask"][:].any()


def test_shipped_model_on_real_davis_frames(shared_dir):
    """The shipped model on the first 24 frames of DAVIS blackswan (a validation sequence it never
    trained on): clearly better than the empty mask, and a mask on every frame that has a cue."""
    import cv2

    from ggd_flow.features.extract import extract_patch_features, load_backbone
    from ggd_flow.metrics.masks import jaccard
    from ggd_flow.motion.flow import FlowConfig, motion_frames
    from ggd_flow.motion.infer import load_gmm, predict_sequence

    shipped = ROOT / "ggd_flow" / "motion" / "weights" / "gmm_alike-n.pt"
    if not shipped.exists():
        pytest.skip("no shipped model yet")
    root = shared_dir / "data" / "davis2016"
    names = sorted((root / "JPEGImages" / "480p" / "blackswan").glob("*.jpg"))[:24]

    def load(path, flag, interpolation):
        image = cv2.resize(cv2.imread(str(path), flag), (320, 180), interpolation=interpolation)
        return image[..., ::-1].copy() if image.ndim == 3 else image > 127

    frames = np.stack([load(p, cv2.IMREAD_COLOR, cv2.INTER_AREA) for p in names])  # [24, 180, 320, 3]
    gts = [load(root / "Annotations" / "480p" / "blackswan" / f"{p.stem}.png", cv2.IMREAD_GRAYSCALE,
                cv2.INTER_NEAREST) for p in names]
    features = extract_patch_features(load_backbone("alike-n"), frames, 14)
    cues = [m.cue for m in motion_frames(iter(frames), FlowConfig())]
    model = load_gmm(torch.load(shipped, weights_only=True), str(shipped))
    masks = [p.mask for p in predict_sequence(model, features, cues, (180, 320), 2)]
    scores = [jaccard(m, g) for m, g in zip(masks[1:], gts[1:])]
    assert all(m.any() for m in masks[1:])
    assert np.mean(scores) > 0.35, scores


def test_residual_of_the_wrong_size_is_refused_before_writing(trained, tmp_path):
    """The refiner needs the flow residual at frame size: a mismatch names it and writes nothing."""
    data_dir = tmp_path / "data"
    shutil.copytree(trained, data_dir)
    flow = zarr.open_group(str(data_dir / "03_flow" / "toy_walker_ci.zarr"), mode="r+")
    count, height, width, _ = flow["residual"].shape
    flow.create_array("residual", shape=(count, height // 2, width, 2), dtype="float16", overwrite=True)
    before = zarr.open_group(str(data_dir / "04_masks" / "toy_walker_ci.zarr"), mode="r")["prob"][:]
    with pytest.raises(StepFailed, match=r"flow residual \(\d+, \d+, \d+, 2\)"):
        run(pipeline(data_dir, TRAIN + ["masks.model=trained"]), only="masks", seqs=["toy_walker_ci"], force=True)
    after = zarr.open_group(str(data_dir / "04_masks" / "toy_walker_ci.zarr"), mode="r")["prob"][:]
    assert np.array_equal(before, after)  # the previous artifact is untouched


def test_refiner_with_memory_trains_and_the_stage_streams_it_the_flow(trained, tmp_path):
    """gmm.refiner.use_previous: the stage feeds the refiner frames, residual and flow frame by frame,
    exactly as the library's predict_sequence does on the same arrays."""
    from ggd_flow.motion.infer import load_gmm, load_refiner, predict_sequence
    from ggd_flow.motion.masks import MasksConfig

    data_dir = tmp_path / "data"
    shutil.copytree(trained, data_dir)
    overrides = TRAIN + ["masks.model=trained", "gmm.refiner.use_previous=true", "gmm.refiner_training.unroll=2"]
    p = pipeline(data_dir, overrides)
    assert run(p, stage="masks", seqs=["toy_walker_ci"]) == [("gmm_train", None), ("masks", "toy_walker_ci")]
    model_file = data_dir / "models" / "gmm" / "alike-n.pt"
    checkpoint = torch.load(model_file, weights_only=True)
    assert checkpoint["refiner"]["config"]["use_previous"] is True and checkpoint["refiner"]["train_config"]["unroll"] == 2
    # 8 steps on a tiny sequence keep the zero-initialised last layer near zero: randomise it, so that
    # every input stream changes the output, and run the stage again on that model.
    torch.manual_seed(0)
    checkpoint["refiner"]["state_dict"]["out.weight"] = torch.randn_like(checkpoint["refiner"]["state_dict"]["out.weight"])
    torch.save(checkpoint, model_file)
    run(p, only="masks", seqs=["toy_walker_ci"], force=True)
    masks = zarr.open_group(str(data_dir / "04_masks" / "toy_walker_ci.zarr"), mode="r")
    assert masks.attrs["refiner_memory"] is True
    flow = zarr.open_group(str(data_dir / "03_flow" / "toy_walker_ci.zarr"), mode="r")
    frames = zarr.open(str(data_dir / "02_frames" / "toy_walker_ci" / "frames.zarr"), mode="r")[:]
    features = zarr.open(str(data_dir / "03_features" / "toy_walker_ci.zarr"), mode="r")[:].astype(np.float32)
    model, refiner = load_gmm(checkpoint, "test"), load_refiner(checkpoint, "test")

    def library(flows: np.ndarray) -> np.ndarray:
        return np.stack([p.prob for p in predict_sequence(model, features, flow["cue"][:], frames.shape[1:3], 2,
                                                          refiner, frames, flow["residual"][:], flows,
                                                          options=MasksConfig().inference_options())])

    expected = library(flow["flow"][:])
    assert np.allclose(masks["prob"][:].astype(np.float32), expected, atol=1e-3)  # float16 storage
    assert np.abs(library(np.zeros_like(flow["flow"][:])) - expected).max() > 1e-2  # the flow stream matters
