"""The report stage in the engine, on the synthetic data directory of tests/report_run.py."""

from __future__ import annotations

import json
import re

import pandas as pd
import pytest

from report_run import BARE, FULL, made_report, make_pipeline


@pytest.fixture(scope="module")
def made():
    return made_report()


def test_runs_after_every_sequence_step(made):
    assert made.steps[-1] == ("report", None)
    for stage in ("ingest", "masks", "mask_eval", "track", "map", "evaluate"):
        assert (stage, FULL) in made.steps and (stage, BARE) in made.steps


def test_prints_the_main_tables(made):
    assert "Table I" in made.printed and "Table II" in made.printed and "report.html" in made.printed
    table_i = made.printed[made.printed.index("Table I"):made.printed.index("Table II")]
    assert re.search(r"this run\s+0\.80\s+0\.30\s+n/a\s+n/a\s+0\.80\*\s+0\.30\*", table_i)


def test_writes_page_markdown_pictures_and_summary(made):
    folder = made.page.parent
    files = folder / "report_files"
    for name in ("report.html", "report.md"):
        links = re.findall(r"report_files/[\w.-]+", (folder / name).read_text())
        assert links and all((folder / link).is_file() for link in links), name
    assert (files / "three.js-LICENSE.txt").read_text().startswith("The MIT License")
    names = sorted(p.name for p in files.iterdir())
    for kind in ("trajectory", "ate", "masks", "renders", "uncertainty"):
        assert f"00_{FULL}_{kind}.png" in names
    # The bare sequence: no ground truth (no ATE plot), no map (no renders, no uncertainty).
    bare = [n for n in names if n.startswith(f"01_{BARE}_")]
    assert bare == [f"01_{BARE}_{kind}" for kind in ("masks.png", "scene.js", "trajectory.png")]
    summary = make_pipeline(made.root).catalog.dataset("report", None).load()
    table_i = summary["tables"]["table_I"]["this run"]
    assert table_i[FULL]["ate_rmse_cm"] == 0.8 and table_i[BARE]["ate_rmse_cm"] is None  # n/a: no ground truth
    assert table_i["Avg."]["ate_rmse_cm"] == 0.8
    table_ii = summary["tables"]["table_II"]["this run"]
    assert table_ii[FULL]["psnr_static_db"] == 31.5 and table_ii[BARE]["psnr_static_db"] == "not run"
    assert summary["sequences"] == [FULL, BARE] and summary["ablations"] == {}


def test_page_content(made):
    folder = made.page.parent
    page = made.page.read_text()
    for heading in ("Summary", "Tables", "3D view", f"Sequence {FULL}", f"Sequence {BARE}", "How the run was made"):
        assert f">{heading}</h2>" in page
    assert f'colspan="2">{FULL}</th>' in page and "Avg.</th>" in page  # grouped header of Table I
    assert "not run" in page and "n/a" in page
    assert '<script type="importmap">' in page and "data:text/javascript;base64," in page
    assert "https://" not in page and "http://" not in page  # nothing is fetched from the network
    scenes = json.loads(re.search(r'data-scenes="([^"]+)"', page).group(1).replace("&quot;", '"'))
    assert set(scenes) == {FULL, BARE}
    scene = (folder / scenes[FULL]).read_text()
    assert '"points": 300' in scene  # the map's 1000 Gaussians, subsampled to report.viewer_points


def test_run_details_list_time_memory_parameters_and_versions(made):
    markdown = (made.page.parent / "report.md").read_text()
    assert "Time and memory per step" in markdown and "parameters of mask_eval" in markdown
    assert "| numpy |" in markdown  # a library version from the manifests


def test_up_to_date_until_an_ablation_table_arrives(made):
    key = ("report", None)
    assert make_pipeline(made.root).state(key).status == "fresh"
    table = make_pipeline(made.root).catalog.data_dir / "07_eval" / "ablations" / "tracking_masks.parquet"
    table.parent.mkdir(parents=True)
    try:
        pd.DataFrame({"variant": ["gmm"], "seq": [FULL], "ate_rmse_cm": [0.8]}).to_parquet(table)
        state = make_pipeline(made.root).state(key)
        assert state.status == "stale" and state.reasons == ["source files changed"]
    finally:
        table.unlink()
        table.parent.rmdir()
    assert make_pipeline(made.root).state(key).status == "fresh"
