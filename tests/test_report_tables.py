"""The paper-layout tables of the report: column groups per sequence, the Avg. group, missing data."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from ggd_flow.report.markdown import grouped_table as markdown_table
from ggd_flow.report.tables import (
    AVERAGE, NOT_RUN, PARTIAL_MARK, RESOURCE_TABLE, TABLE_I, TABLE_II, cell_text, formatted_cells, header_rows, is_empty,
    paper_table, table_text,
)

SEQUENCES = ["walker", "crowd", "desk"]


def evaluation() -> pd.DataFrame:
    """Three sequences: two with ground truth, one without (NaN), no mapping columns."""
    return pd.DataFrame({
        "seq": SEQUENCES,
        "ate_rmse_cm": [1.0, 3.0, float("nan")],
        "ate_std_cm": [0.5, 1.5, float("nan")],
    })


def test_layout_groups_sequences_then_average():
    table = paper_table(evaluation(), TABLE_I, SEQUENCES, title="Table I")
    assert table.groups == ("walker", "crowd", "desk", AVERAGE)
    assert list(table.cells.columns) == [(g, m.column) for g in table.groups for m in TABLE_I]
    assert list(table.cells.index) == ["this run"]
    groups, labels = header_rows(table)
    assert groups == ["", "walker", "", "crowd", "", "desk", "", AVERAGE, ""]
    assert labels == [""] + ["ATE [cm]", "Std [cm]"] * 4


def test_average_skips_missing_values_and_says_so():
    table = paper_table(evaluation(), TABLE_I, SEQUENCES, title="Table I")
    assert table.cells.loc["this run", (AVERAGE, "ate_rmse_cm")] == pytest.approx(2.0)
    assert table.cells.loc["this run", (AVERAGE, "ate_std_cm")] == pytest.approx(1.0)
    assert math.isnan(table.cells.loc["this run", ("desk", "ate_rmse_cm")])
    row = formatted_cells(table)[0]
    assert row == ["this run", "1.00", "0.50", "3.00", "1.50", "n/a", "n/a", "2.00" + PARTIAL_MARK, "1.00" + PARTIAL_MARK]
    assert PARTIAL_MARK in table_text(table).splitlines()[-1]


def test_full_average_is_unmarked():
    table = paper_table(evaluation().iloc[:2], TABLE_I, SEQUENCES[:2], title="Table I")
    assert not table.partial and formatted_cells(table)[0][-2:] == ["2.00", "1.00"]


def test_missing_columns_and_sequences_are_not_run():
    # Table II before mapping: the columns are absent; a sequence without an evaluation row.
    table = paper_table(evaluation().iloc[:2], TABLE_II, SEQUENCES, title="Table II")
    assert is_empty(table)
    assert set(formatted_cells(table)[0][1:]) == {NOT_RUN}
    table_i = paper_table(evaluation().iloc[:2], TABLE_I, SEQUENCES, title="Table I")
    assert table_i.cells.loc["this run", ("desk", "ate_rmse_cm")] == NOT_RUN and not is_empty(table_i)


def test_no_results_at_all():
    table = paper_table(pd.DataFrame(), TABLE_I, SEQUENCES, title="Table I")
    assert is_empty(table) and formatted_cells(table)[0][-1] == NOT_RUN


def test_all_nan_average_is_not_available():
    results = pd.DataFrame({"seq": SEQUENCES[:1], "ate_rmse_cm": [float("nan")], "ate_std_cm": [float("nan")]})
    table = paper_table(results, TABLE_I, SEQUENCES[:1], title="Table I")
    assert formatted_cells(table)[0][-2:] == ["n/a", "n/a"]


def test_rows_per_variant_and_other_aggregates():
    results = pd.DataFrame({
        "stage": ["track", "track", "map", "map"], "seq": ["walker", "crowd"] * 2,
        "wall_s": [10.0, 30.0, 100.0, 50.0], "peak_rss_mb": [400.0, 500.0, 900.0, 800.0],
    })
    table = paper_table(results, RESOURCE_TABLE, ["walker", "crowd"], title="time", row_column="stage", aggregate_label="all")
    assert list(table.cells.index) == ["track", "map"] and table.groups[-1] == "all"
    assert table.cells.loc["track", ("all", "wall_s")] == 40.0  # summed
    assert table.cells.loc["map", ("all", "peak_rss_mb")] == 900.0  # the largest


def test_text_and_markdown_line_up():
    table = paper_table(evaluation(), TABLE_I, SEQUENCES, title="Table I")
    lines = table_text(table).splitlines()
    assert lines[0] == "Table I" and "walker" in lines[1] and AVERAGE in lines[1]
    assert len({len(line) for line in lines[2:4]}) == 1  # labels and values aligned
    markdown = markdown_table(table)
    header = next(line for line in markdown if line.startswith("|"))
    assert header.count("|") == 10  # 9 columns
    assert any("**ATE [cm]**" in line for line in markdown)


def test_cell_text():
    assert cell_text(1.23456, 2) == "1.23" and cell_text(float("nan"), 2) == "n/a" and cell_text(NOT_RUN, 2) == NOT_RUN


def test_results_need_a_sequence_column():
    with pytest.raises(ValueError, match="no 'seq' column"):
        paper_table(pd.DataFrame({"ate_rmse_cm": [1.0]}), TABLE_I, SEQUENCES, title="Table I")


def test_ablation_tables_have_a_row_per_variant():
    from ggd_flow.report.build import ablation_tables
    from ggd_flow.report.data import RunArtifacts

    frame = pd.DataFrame({"variant": ["gmm", "gmm", "none", "none"], "seq": ["walker", "crowd"] * 2,
                          "ate_rmse_cm": [0.8, 1.0, 2.5, 3.0], "note": ["", "", "x", "y"]})
    (table,) = ablation_tables(RunArtifacts([], [], ablations={"tracking masks": frame}))
    assert table.title == "tracking masks" and [m.column for m in table.metrics] == ["ate_rmse_cm"]  # text columns left out
    assert formatted_cells(table) == [["gmm", "0.80", "1.00", "0.90"], ["none", "2.50", "3.00", "2.75"]]
    assert "| none | 2.50 | 3.00 | 2.75 |" in markdown_table(table)
    with pytest.raises(Exception, match="has no column"):
        ablation_tables(RunArtifacts([], [], ablations={"bad": frame.drop(columns="variant")}))
