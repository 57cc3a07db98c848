"""The benchmarks' ablation tables (benchmarks/ablation_tables.py): partial reruns merge by (variant, sequence)."""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from ablation_tables import save_ablation_table  # noqa: E402


def rows(*entries):
    return pd.DataFrame([{"variant": v, "seq": s, "ate_rmse_cm": x} for v, s, x in entries])


def test_a_partial_rerun_replaces_only_its_own_variant_and_sequence_pairs(tmp_path):
    save_ablation_table(tmp_path, "tracking", rows(("gmm", "a", 1.0), ("none", "a", 2.0), ("gmm", "b", 3.0)))
    out = save_ablation_table(tmp_path, "tracking", rows(("gmm", "a", 0.5), ("gt", "c", 0.1)))
    table = pd.read_parquet(out).sort_values(["variant", "seq"]).reset_index(drop=True)
    expected = rows(("gmm", "a", 0.5), ("gmm", "b", 3.0), ("gt", "c", 0.1), ("none", "a", 2.0))
    pd.testing.assert_frame_equal(table, expected)
    assert not list(out.parent.glob(".*.tmp"))  # written through a temporary sibling, renamed


def test_a_table_must_start_with_variant_and_seq(tmp_path):
    with pytest.raises(AssertionError, match="starts with variant, seq"):
        save_ablation_table(tmp_path, "mapping", pd.DataFrame([{"seq": "a", "variant": "full", "psnr": 1.0}]))
