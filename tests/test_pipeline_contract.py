"""The real pipeline's contract: stage names, artifact locations, fast start-up."""

import os
import subprocess
import sys

from conftest import ROOT

from ggd_flow.engine.catalog import load_catalog
from ggd_flow.engine.runner import Pipeline

CONTRACT = {
    "ingest": {"frames": "02_frames/s/frames.zarr", "frames_index": "02_frames/s/frames.parquet", "gt_poses": "02_frames/s/gt_poses.parquet"},
    "features": {"features": "03_features/s.zarr"},
    "depth": {"depth": "03_depth/s.zarr"},
    "gmm_train": {"gmm_model": "models/gmm/alike-n.pt"},
    "masks": {"masks": "04_masks/s.zarr"},
    "track": {"trajectory": "05_tracking/s/trajectory.txt"},
    "evaluate": {"metrics": "07_eval/s.parquet"},
}


def test_stage_names_and_artifact_locations(tmp_path):
    catalog = load_catalog([ROOT / "catalog.yaml"], data_dir=tmp_path)
    pipeline = Pipeline(catalog)
    assert list(pipeline.stages)[:6] == ["ingest", "features", "depth", "flow", "gmm_train", "masks"]
    for stage, outputs in CONTRACT.items():
        for dataset, path in outputs.items():
            assert pipeline.producers[dataset] == stage
            assert catalog.dataset(dataset, "s").filepath == tmp_path / path
    assert pipeline.stages["map"].outputs and all(
        str(catalog.dataset(n, "s").filepath).startswith(str(tmp_path / "06_map" / "s")) for n in pipeline.stages["map"].outputs
    )


def test_status_and_list_import_no_heavy_library(tmp_path):
    probe = (
        "import sys; from ggd_flow.cli import main;"
        f"[main(['--data-dir', {str(tmp_path)!r}, c]) for c in ('list', 'status')];"
        "print('HEAVY', [m for m in ('torch', 'zarr', 'dask', 'pyarrow', 'skimage') if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, env=dict(os.environ))
    assert "HEAVY []" in out.stdout, out.stdout + out.stderr
    assert "ingest     toy_walker  missing  never run" in out.stdout


def test_ci_catalog_status_lists_every_step(tmp_path):
    catalog = load_catalog([ROOT / "catalog.yaml", ROOT / "catalogs" / "ci.yaml"], data_dir=tmp_path)
    pipeline = Pipeline(catalog)
    states = {key: pipeline.state(key).status for name in pipeline.stages for key in pipeline.steps_of(name, catalog.sequences)}
    assert set(states.values()) == {"missing"} and ("gmm_train", None) in states
