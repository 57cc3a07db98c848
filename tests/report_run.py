"""A small synthetic data directory for the report stage's tests: fake upstream stages write every
artifact the report reads (the real mask_eval and report stages run on them).

Sequence ``walker`` has everything: ground truth, masks, a trajectory, a map with renders and
uncertainty. Sequence ``desk`` has no ground truth and no map (its map step writes nothing), so
the report must say "n/a" and "not run" for it.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import io
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ggd_flow.engine.catalog import load_catalog
from ggd_flow.engine.parallel import run_sequential
from ggd_flow.engine.runner import Pipeline
from ggd_flow.engine.stage import Stage
from ggd_flow.geometry import pose_to_tum, quat_to_rotation
from ggd_flow.io.poses import POSE_COLUMNS
from ggd_flow.mapping.ply import write_gaussian_ply
from stages import mask_eval, report

ROOT = Path(__file__).resolve().parents[1]
FULL, BARE = "walker", "desk"
FRAMES, SIZE, KEYFRAME_EVERY = 24, (48, 64), 4
CATALOG = """
sequences:
  walker: {source: toy, seed: 1, frames: 24, size: [48, 64], movers: 1}
  desk: {source: toy, seed: 2, frames: 24, size: [48, 64], movers: 1}
params:
  report:
    strip_frames: 4
    viewer_points: 300
"""


def mover(frame: int) -> np.ndarray:  # -> [H, W] bool: a square crossing the frame
    mask = np.zeros(SIZE, bool)
    left = 4 + 2 * frame
    mask[14:34, left:left + 12] = True
    return mask


def frames() -> np.ndarray:  # [N, H, W, 3] uint8: a colour gradient with a grey square moving over it
    rows, cols = np.mgrid[0:SIZE[0], 0:SIZE[1]]
    background = np.stack([4 * cols, 5 * rows, np.full(SIZE, 120)], axis=-1).clip(0, 255).astype(np.uint8)
    out = np.repeat(background[None], FRAMES, axis=0)
    for index in range(FRAMES):
        out[index][mover(index)] = 230
    return out


def ground_truth() -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(FRAMES) / 10.0
    poses = np.tile(np.eye(4), (FRAMES, 1, 1))
    poses[:, :3, 3] = np.column_stack([np.sin(t), 0.5 * t, 0.05 * np.cos(3 * t)])
    poses[:, :3, :3] = quat_to_rotation(np.column_stack([0.1 * t, np.zeros(FRAMES), 0.05 * t, np.ones(FRAMES)]))
    return 100.0 + t, poses


def run_ingest(ctx):
    timestamps, poses = ground_truth()
    ctx.save("frames", frames())
    ctx.save("frames_index", pd.DataFrame({"index": np.arange(FRAMES), "timestamp": timestamps, "source_file": ["f.png"] * FRAMES}))
    if ctx.seq == FULL:
        ctx.save("gt_masks", np.stack([mover(i) for i in range(FRAMES)]))
        table = {"index": np.arange(FRAMES), "timestamp": timestamps, **dict(zip(POSE_COLUMNS, pose_to_tum(poses).T))}
        ctx.save("gt_poses", pd.DataFrame(table))


def run_masks(ctx):
    truth = np.stack([mover(i) for i in range(FRAMES)])
    predicted = np.roll(truth, 2, axis=2)  # a little off
    ctx.save("masks", {"prob": predicted.astype(np.float16) * 0.9, "mask": predicted})


def estimate() -> tuple[np.ndarray, np.ndarray]:
    """The ground truth at scale 0.5, rotated, shifted and a little noisy: what a monocular tracker gives."""
    timestamps, poses = ground_truth()
    rotation = quat_to_rotation(np.array([0.2, -0.1, 0.4, 0.9]))
    out = poses.copy()
    noise = np.random.default_rng(0).normal(scale=0.01, size=(FRAMES, 3))
    out[:, :3, 3] = 0.5 * (poses[:, :3, 3] + noise) @ rotation.T + np.array([1.0, 2.0, 3.0])
    return timestamps, out


def run_track(ctx):
    timestamps, poses = estimate()
    ctx.save("trajectory", (timestamps, poses))
    keep = np.arange(0, FRAMES, KEYFRAME_EVERY)
    ctx.save("keyframes", pd.DataFrame({"keyframe": np.arange(len(keep)), "index": keep, "timestamp": timestamps[keep]}))


def run_map(ctx):
    if ctx.seq != FULL:
        return {"note": "nothing mapped"}
    rng = np.random.default_rng(3)
    count = 1000
    write_gaussian_ply(ctx.output_path("gaussians"), rng.normal(size=(count, 3)) + np.array([1.0, 2.0, 4.0]), rng.random((count, 3)),
                       np.full(count, 0.5), np.full((count, 3), 0.01), np.tile([1.0, 0.0, 0.0, 0.0], (count, 1)))
    renders = np.clip(frames().astype(int) + rng.integers(-6, 7, (FRAMES, *SIZE, 3)), 0, 255).astype(np.uint8)
    ctx.save("renders", {"rgb": renders, "depth": np.full((FRAMES, *SIZE), 2.0, np.float32)})
    uncertainty = np.stack([0.2 + 2.0 * mover(i) for i in range(FRAMES)]).astype(np.float16)
    ctx.save("uncertainty", {"uncertainty": uncertainty})


def run_evaluate(ctx):
    row = {"seq": ctx.seq, "align": "sim3", "ate_rmse_cm": float("nan"), "ate_std_cm": float("nan"), "scale": float("nan"),
           "ate_rmse_percent_of_path": float("nan"), "note": "no ground truth"}
    if ctx.has_input("gt_poses"):
        row.update(ate_rmse_cm=0.8, ate_std_cm=0.3, scale=2.0, ate_rmse_percent_of_path=0.5, note="")
    if ctx.has_input("renders"):
        row.update(psnr_static_db=31.5, ssim_static=0.91, lpips_static=float("nan"), render_mask_source="gt")
    ctx.save("metrics", pd.DataFrame([row]))


STAGES = {
    "ingest": Stage(name="ingest", version="1", outputs=("frames", "frames_index", "gt_poses", "gt_masks"),
                    optional_outputs=("gt_poses", "gt_masks"), run=run_ingest),
    "masks": Stage(name="masks", version="1", inputs=("frames",), outputs=("masks",), run=run_masks),
    "mask_eval": mask_eval.STAGE,
    "track": Stage(name="track", version="1", inputs=("frames_index",), outputs=("trajectory", "keyframes"), run=run_track),
    "map": Stage(name="map", version="1", inputs=("trajectory",), outputs=("gaussians", "renders", "uncertainty"),
                 optional_outputs=("gaussians", "renders", "uncertainty"), run=run_map),
    "evaluate": Stage(name="evaluate", version="1", inputs=("trajectory",), optional_inputs=("gt_poses", "renders"),
                      outputs=("metrics",), run=run_evaluate),
    "report": report.STAGE,
}


def make_pipeline(data_dir: Path) -> Pipeline:
    catalog_file = data_dir / "report-test.yaml"
    catalog_file.parent.mkdir(parents=True, exist_ok=True)
    catalog_file.write_text(CATALOG)
    return Pipeline(load_catalog([ROOT / "catalog.yaml", catalog_file], [], data_dir / "data"), stages=STAGES)


def run_report(pipeline: Pipeline) -> list:
    """Run the report and what it needs; the keys of the steps that ran."""
    plan, _ = pipeline.plan(stage="report")
    run_sequential(pipeline, plan)
    return [step.key for step in plan]


@dataclass(frozen=True)
class MadeReport:
    root: Path
    """Holds the catalog file and ``data/``: ``make_pipeline(root)`` opens it again."""
    steps: list
    printed: str
    """What the run printed (the report stage prints the main tables)."""

    @property
    def page(self) -> Path:
        return make_pipeline(self.root).catalog.dataset("report_html", None).filepath


@functools.cache
def made_report() -> MadeReport:
    """The report of the synthetic data directory, made once for every test module that reads it
    (its pictures take seconds); tests must not change it."""
    root = Path(tempfile.mkdtemp(prefix="ggd-report-test-"))
    atexit.register(shutil.rmtree, root, ignore_errors=True)
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        steps = run_report(make_pipeline(root))
    return MadeReport(root, steps, printed.getvalue())
