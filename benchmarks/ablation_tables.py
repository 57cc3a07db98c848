"""Where the benchmarks leave their ablation tables for the report: ``DATA/07_eval/ablations/{name}.parquet``.

One row per (variant, sequence) with numeric metric columns; the report shows every such table
(docs/report.md, "Ablation tables").
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd


def save_ablation_table(data_dir: Path, name: str, table: pd.DataFrame) -> Path:
    """Write ``table`` (columns ``variant``, ``seq``, metrics) as ``{name}.parquet``, keeping the earlier rows of
    (variant, sequence) pairs this table does not have (a benchmark may be run a few sequences or variants at a
    time). Written to a temporary sibling and renamed, so the report never reads half a file."""
    assert list(table.columns[:2]) == ["variant", "seq"], f"an ablation table starts with variant, seq; got {list(table.columns)}"
    out = Path(data_dir) / "07_eval" / "ablations" / f"{name}.parquet"
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.exists():
        earlier = pd.read_parquet(out)
        replaced = pd.MultiIndex.from_frame(earlier[["variant", "seq"]]).isin(pd.MultiIndex.from_frame(table[["variant", "seq"]]))
        table = pd.concat([earlier[~replaced], table], ignore_index=True)
    temporary = out.with_name(f".{out.name}.tmp")
    table.to_parquet(temporary, index=False)
    temporary.replace(out)
    return out
