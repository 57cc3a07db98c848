"""The ingest writer as a plain library function: no engine, no catalog (tests/test_ingest_stage.py
covers it through the stage)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import zarr

from ggd_flow.errors import InputDataError
from ggd_flow.geometry import intrinsics_from_attrs
from ggd_flow.io.ingest import IngestPaths, ingest_sequence
from ggd_flow.io.poses import read_poses
from ggd_flow.io.sources import open_source
from ggd_flow.io.spec import IngestConfig, SequenceSpec
from ggd_flow.io.toy_writer import ensure_toy_sequence
from ggd_flow.toy import ToyConfig, generate, intrinsics

CONFIG = ToyConfig(seed=3, frames=3, size=(24, 32), movers=1)


def paths(root) -> IngestPaths:
    return IngestPaths(**{name: root / f"{name}.{ext}" for name, ext in
                          (("frames", "zarr"), ("frames_index", "parquet"), ("gt_poses", "parquet"), ("gt_depth", "zarr"), ("gt_masks", "zarr"))})


@pytest.fixture(scope="module")
def toy_source(tmp_path_factory):
    folder = ensure_toy_sequence(tmp_path_factory.mktemp("raw") / "toy", CONFIG)
    return open_source(SequenceSpec(seq="toy", source="toy", path=folder), max_dt=0.02)


def test_ingest_sequence_writes_every_artifact(tmp_path, toy_source):
    seen = []

    def progress(items, total=None):
        seen.append(total)
        return items

    out = paths(tmp_path)
    counts = ingest_sequence(toy_source, IngestConfig(), out, progress=progress)
    assert seen == [3]
    assert counts == {"frames": 3, "size": [24, 32], "source": "toy", "gt_poses": 3, "gt_depth": 3, "depth_missing": 0, "gt_masks": 3, "skipped": []}
    frames = zarr.open_array(str(out.frames), mode="r")
    assert frames.shape == (3, 24, 32, 3) and frames.chunks == (1, 24, 32, 3)
    np.testing.assert_allclose(intrinsics_from_attrs(dict(frames.attrs)), intrinsics(CONFIG), atol=1e-8)
    truth = list(generate(CONFIG))
    np.testing.assert_array_equal(frames[:], np.stack([f.rgb for f in truth]))
    timestamps, poses = read_poses(out.gt_poses)
    np.testing.assert_allclose(timestamps, [f.timestamp for f in truth])
    np.testing.assert_allclose(poses, np.stack([f.pose for f in truth]), atol=1e-6)
    assert pd.read_parquet(out.frames_index)["index"].tolist() == [0, 1, 2]


def test_a_bad_frame_fails_or_is_skipped(tmp_path, toy_source):
    bad = toy_source.frames[1].source_file
    original = open(bad, "rb").read()
    try:
        open(bad, "wb").write(b"garbage")
        with pytest.raises(InputDataError, match="cannot be decoded") as failure:
            ingest_sequence(toy_source, IngestConfig(), paths(tmp_path / "strict"))
        assert failure.value.frame == 1
        counts = ingest_sequence(toy_source, IngestConfig(skip_bad_frames=True), paths(tmp_path / "lenient"))
    finally:
        open(bad, "wb").write(original)
    assert counts["frames"] == 2 and [s["position"] for s in counts["skipped"]] == [1]
