"""Tables in the layout of the paper's Tables I and II: one column group per sequence, then an
aggregate group (``Avg.``), one row per method or variant.

A cell holds a float (NaN: the step ran but the number does not exist, e.g. no ground truth) or
:data:`NOT_RUN` (the column or the sequence's row is absent: its stage has not run). The
aggregate is taken over the sequences that have a finite value; a cell that covers fewer than
all of them is listed in :attr:`PaperTable.partial` and marked with :data:`PARTIAL_MARK` when
formatted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

NOT_RUN = "not run"
NOT_AVAILABLE = "n/a"
AVERAGE = "Avg."
PARTIAL_MARK = "*"
AGGREGATES = {"mean": np.mean, "sum": np.sum, "max": np.max}


@dataclass(frozen=True)
class Metric:
    """One column of a table: ``column`` of the results, shown as ``label`` with ``decimals``."""

    column: str
    label: str
    decimals: int = 2
    aggregate: str = "mean"
    """How the aggregate group combines sequences: a key of :data:`AGGREGATES`."""


TABLE_I = (Metric("ate_rmse_cm", "ATE [cm]", 2), Metric("ate_std_cm", "Std [cm]", 2))
"""The paper's Table I: ATE RMSE and its standard deviation, cm, after Sim(3) alignment."""
TABLE_II = (Metric("psnr_static_db", "PSNR↑", 2), Metric("ssim_static", "SSIM↑", 3), Metric("lpips_static", "LPIPS↓", 3))
"""The paper's Table II: rendering quality on static regions."""
MASK_TABLE = (Metric("J_mean", "J↑", 3), Metric("F_mean", "F↑", 3))
"""DAVIS region (J) and boundary (F) scores of the motion masks."""
RESOURCE_TABLE = (Metric("wall_s", "wall [s]", 1, "sum"), Metric("peak_rss_mb", "peak [MiB]", 0, "max"))
"""Per stage and sequence: wall time (summed over sequences) and peak resident memory (the largest)."""


@dataclass(frozen=True)
class PaperTable:
    title: str
    metrics: tuple[Metric, ...]
    groups: tuple[str, ...]
    """Column groups: the sequences, then the aggregate label."""
    cells: pd.DataFrame
    """Index: row labels; columns: MultiIndex (group, metric column); values float or NOT_RUN."""
    caption: str = ""
    partial: frozenset = field(default_factory=frozenset)
    """(row label, metric column) whose aggregate covers only some of the sequences."""


def paper_table(
    results: pd.DataFrame,
    metrics: tuple[Metric, ...],
    sequences: list[str],
    *,
    title: str,
    caption: str = "",
    row_column: str | None = None,
    row_label: str = "this run",
    aggregate_label: str = AVERAGE,
) -> PaperTable:
    """Lay out ``results`` (one row per sequence, or per (``row_column``, sequence); a ``seq`` column
    and the metrics' columns, any of them possibly absent or holding NOT_RUN) as a :class:`PaperTable`."""
    if "seq" not in results.columns and len(results):
        raise ValueError(f"results for table '{title}' have no 'seq' column (columns: {list(results.columns)})")
    row_labels = list(dict.fromkeys(results[row_column].astype(str))) if row_column and len(results) else [row_label]
    groups = tuple(sequences) + (aggregate_label,)
    columns = pd.MultiIndex.from_tuples([(group, metric.column) for group in groups for metric in metrics])
    cells = pd.DataFrame(NOT_RUN, index=pd.Index(row_labels, name=row_column or ""), columns=columns, dtype=object)
    partial = set()
    for label in row_labels:
        rows = results[results[row_column].astype(str) == label] if row_column and len(results) else results
        for metric in metrics:
            values = []
            for seq in sequences:
                value = _cell(rows, seq, metric.column)
                cells.loc[label, (seq, metric.column)] = value
                if not isinstance(value, str):
                    values.append(value)
            finite = [v for v in values if math.isfinite(v)]
            if finite:
                cells.loc[label, (aggregate_label, metric.column)] = float(AGGREGATES[metric.aggregate](finite))
                if len(finite) < len(sequences):
                    partial.add((label, metric.column))
            elif values:
                cells.loc[label, (aggregate_label, metric.column)] = float("nan")
    return PaperTable(title, tuple(metrics), groups, cells, caption, frozenset(partial))


def _cell(rows: pd.DataFrame, seq: str, column: str) -> float | str:
    """The value of ``column`` for ``seq`` (the last row if there are several), or NOT_RUN."""
    if column not in rows.columns or not len(rows):
        return NOT_RUN
    match = rows.loc[rows["seq"] == seq, column]
    if not len(match) or (isinstance(match.iloc[-1], str) and match.iloc[-1] == NOT_RUN):
        return NOT_RUN
    value = pd.to_numeric(match.iloc[-1:], errors="coerce").iloc[0]
    return float(value) if pd.notna(value) else float("nan")


def cell_text(value: float | str, decimals: int) -> str:
    """``1.23``, ``n/a`` (NaN) or ``not run``."""
    if isinstance(value, str):
        return value
    return NOT_AVAILABLE if not math.isfinite(value) else f"{value:.{decimals}f}"


def formatted_cells(table: PaperTable) -> list[list[str]]:
    """Body rows as text: row label, then one cell per (group, metric) in column order."""
    body = []
    aggregate = table.groups[-1]
    for label in table.cells.index:
        row = [str(label)]
        for group in table.groups:
            for metric in table.metrics:
                text = cell_text(table.cells.loc[label, (group, metric.column)], metric.decimals)
                if group == aggregate and (label, metric.column) in table.partial:
                    text += PARTIAL_MARK
                row.append(text)
        body.append(row)
    return body


def footnote(table: PaperTable) -> str:
    """What the marks of the table mean, or ''."""
    return f"{PARTIAL_MARK} over the sequences that have the number." if table.partial else ""


def is_empty(table: PaperTable) -> bool:
    """True when no cell holds a number (nothing of it has run)."""
    return all(isinstance(v, str) for v in table.cells.to_numpy().ravel())


def header_rows(table: PaperTable) -> tuple[list[str], list[str]]:
    """The two header lines of a flat rendering: group names over their first column, then metric labels."""
    groups = [table.cells.index.name or ""]
    labels = [""]
    for group in table.groups:
        groups += [group] + [""] * (len(table.metrics) - 1)
        labels += [metric.label for metric in table.metrics]
    return groups, labels


def table_text(table: PaperTable) -> str:
    """Fixed-width text for the terminal: title, group names centred over their columns, metric
    labels, rows, footnote."""
    _, labels = header_rows(table)
    body = formatted_cells(table)
    widths = [max(len(line[i]) for line in [labels] + body) for i in range(len(labels))]
    gap = "  "
    span = len(table.metrics)
    groups = [(table.cells.index.name or "").ljust(widths[0])]
    for start, group in zip(range(1, len(widths), span), table.groups):
        groups.append(group.center(sum(widths[start:start + span]) + len(gap) * (span - 1)))
    lines = [table.title, gap.join(groups).rstrip()]
    for line in [labels] + body:
        lines.append(gap.join(text.ljust(w) if i == 0 else text.rjust(w) for i, (text, w) in enumerate(zip(line, widths))).rstrip())
    note = footnote(table)
    return "\n".join(lines + ([note] if note else []))
