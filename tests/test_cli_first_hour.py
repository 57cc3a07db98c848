"""A new user's first hour with the command line (issue 17): --version, pasteable resume hints,
``params`` with where each value came from, ``clean`` and what a finished run points at."""

from __future__ import annotations

import shlex
from pathlib import Path
from types import SimpleNamespace

import pytest

import ggd_flow
from conftest import run_cli

EXTRA = """
params:
  make: {value: 7}
sequences:
  alpha: {frames: 2, params: {double: {factor: 3}}}
  beta: {frames: 2}
"""


def _extra(fake_catalog: Path) -> Path:
    path = fake_catalog.parent / "extra.yaml"
    path.write_text(EXTRA)
    return path


def test_version_prints_name_and_version():
    out = run_cli("--version")
    assert out.returncode == 0
    assert out.stdout.strip() == f"ggd-flow {ggd_flow.__version__}"


def test_resume_hint_reproduces_the_invocation(fake_catalog):
    extra = _extra(fake_catalog)
    data_dir = fake_catalog.parent / "my data"
    given = ["--base-catalog", str(fake_catalog), "--catalog", str(extra), "--data-dir", str(data_dir),
             "--params", "make.fail_at=1", "--params", "make.sleep_s=0"]
    failed = run_cli(*given, "run", check=False)
    assert failed.returncode == 1
    hint = failed.stderr.split("resume with: ", 1)[1].strip()
    assert hint == " ".join(shlex.quote(w) for w in ["ggd-flow", *given, "run", "--stage", "make", "--seq", "alpha"])
    words = shlex.split(hint)
    assert words[0] == "ggd-flow"
    # Pasted as is, it runs the same step of the same run (same catalogs, data dir, params): it fails the same way.
    again = run_cli(*words[1:], check=False)
    assert again.returncode == 1 and "stage 'make' failed for sequence 'alpha' at frame 1" in again.stderr
    # With the cause fixed, it resumes into the same data directory.
    fixed = [w if w != "make.fail_at=1" else "make.fail_at=-1" for w in words[1:]]
    run_cli(*fixed)
    assert (data_dir / "manifests" / "make" / "alpha.json").exists()
    assert (data_dir / "runs.log").read_text().count("make alpha") == 3


def _params_lines(stdout: str) -> dict[str, tuple[str, str]]:
    rows = {}
    for line in stdout.splitlines():
        setting, _, source = line.partition("  # from ")
        key, _, value = setting.strip().partition(": ")
        rows[key] = (value, source)
    return rows


def test_params_shows_every_overlay_and_its_source(fake_catalog):
    extra = _extra(fake_catalog)
    base = ("--base-catalog", str(fake_catalog), "--catalog", str(extra), "--params", "make.sleep_s=0.5")
    rows = _params_lines(run_cli(*base, "params").stdout)
    assert rows == {
        "make.value": ("7", "extra.yaml"),
        "make.sleep_s": ("0.5", "--params"),
        "make.fail_at": ("-1", "catalog.yaml"),
        "double.factor": ("2", "catalog.yaml"),
    }
    rows = _params_lines(run_cli(*base, "params", "--seq", "alpha").stdout)
    assert rows["double.factor"] == ("3", "sequence alpha")
    assert rows["make.sleep_s"] == ("0.5", "--params")
    bad = run_cli(*base, "params", "--seq", "nope", check=False)
    assert bad.returncode == 2 and "unknown sequence 'nope'" in bad.stderr


def test_parameter_sources_replaced_subtree(tmp_path, fake_catalog):
    from ggd_flow.engine.catalog import load_catalog, parameter_sources

    # The default catalog declares make.extra as a section; overlays may only set declared parameters.
    fake_catalog.write_text(fake_catalog.read_text().replace("fail_at: -1}", "fail_at: -1, extra: {a: 0}}"))
    over = tmp_path / "over.yaml"
    over.write_text("params:\n  make: {value: 1, sleep_s: 0.0, fail_at: -1, extra: {a: 1}}\n")
    again = tmp_path / "again.yaml"
    again.write_text("params:\n  make: {extra: 5}\n")
    catalog = load_catalog([fake_catalog, over, again], ["make.value=3"])
    rows = {key: (value, source) for key, value, source in parameter_sources(catalog)}
    assert rows["make.extra"] == (5, "again.yaml") and "make.extra.a" not in rows
    assert rows["make.value"] == (3, "--params") and rows["make.sleep_s"] == (0.0, "over.yaml")


def test_clean_dry_run_then_remove(fake_catalog):
    data_dir = fake_catalog.parent / "data"
    base = ("--base-catalog", str(fake_catalog))
    run_cli(*base, "run")
    dry = run_cli(*base, "clean", "--stage", "double", "--seq", "alpha", "--dry-run").stdout
    assert f"would remove double[alpha]: {data_dir / 'manifests' / 'double' / 'alpha.json'}" in dry
    assert f"would remove double[alpha]: {data_dir / 'doubled' / 'alpha.zarr'}" in dry
    assert "beta" not in dry and (data_dir / "doubled" / "alpha.zarr").exists()
    out = run_cli(*base, "clean", "--stage", "double", "--seq", "alpha").stdout
    assert "removing double[alpha]" in out
    assert not (data_dir / "doubled" / "alpha.zarr").exists() and not (data_dir / "manifests" / "double" / "alpha.json").exists()
    assert (data_dir / "doubled" / "beta.zarr").exists() and (data_dir / "numbers" / "alpha.zarr").exists()
    status = run_cli(*base, "status").stdout
    assert "double  alpha     missing" in status and "double  beta      fresh" in status
    # Everything (global stages too when no --seq is given); a second clean finds nothing.
    everything = run_cli(*base, "clean").stdout
    assert "removing total:" in everything and "removing make[beta]" in everything
    assert not (data_dir / "total.json").exists()
    assert not list((data_dir / "numbers").glob("*.zarr")) and not list((data_dir / "manifests").rglob("*/*.json"))
    assert "nothing to remove" in run_cli(*base, "clean").stdout


def test_clean_refuses_paths_outside_the_data_dir(fake_catalog, tmp_path):
    outside = tmp_path / "elsewhere" / "total.json"
    outside.parent.mkdir()
    outside.write_text("{}")
    extra = tmp_path / "outside.yaml"
    extra.write_text(f'datasets:\n  total: {{type: json, filepath: "{outside}"}}\n')
    refused = run_cli("--base-catalog", str(fake_catalog), "--catalog", str(extra), "clean", check=False)
    assert refused.returncode == 2 and "outside the data directory" in refused.stderr and str(outside) in refused.stderr
    assert outside.exists()


def test_clean_takes_the_data_dir_lock(fake_catalog):
    from ggd_flow.engine.lock import data_dir_lock

    data_dir = fake_catalog.parent / "data"
    run_cli("--base-catalog", str(fake_catalog), "run", "--stage", "make")
    with data_dir_lock(data_dir, 0):
        refused = run_cli("--base-catalog", str(fake_catalog), "clean", "--lock-wait", "0", check=False)
    assert refused.returncode == 2 and "in use by" in refused.stderr
    assert (data_dir / "numbers" / "alpha.zarr").exists()


def test_end_of_run_says_where_outputs_are_and_what_next(fake_catalog):
    data_dir = fake_catalog.parent / "data"
    out = run_cli("--base-catalog", str(fake_catalog), "run", "--to", "double").stdout
    assert "done: 4 step(s)" in out
    assert f"outputs are under {data_dir}" in out
    assert "numbers/{seq}.zarr" in out and "doubled/{seq}.zarr" in out
    assert "ggd-flow status" in out and "ggd-flow show doubled --seq alpha" in out


def test_end_of_run_points_at_the_evaluation_tables(capsys, tmp_path):
    from ggd_flow.cli import _print_next_steps

    catalog = SimpleNamespace(data_dir=tmp_path, datasets={"metrics": {"filepath": "07_eval/{seq}.parquet"}})
    stages = {"evaluate": SimpleNamespace(outputs=("metrics",))}
    plan = [SimpleNamespace(key=("evaluate", "s1"))]
    _print_next_steps(SimpleNamespace(catalog=catalog, stages=stages), plan)
    out = capsys.readouterr().out
    assert f"evaluation tables: {tmp_path / '07_eval'}/" in out
    assert "ggd-flow show metrics --seq s1" in out


@pytest.mark.parametrize("overlay", [
    "params:\n  masks:\n    dilation_radus: 3\n",
    "extend: true\nsequences:\n  extra_toy:\n    source: toy\n    params:\n      masks:\n        dilation_radus: 3\n",
])
def test_a_misspelled_parameter_in_a_catalog_is_refused_like_on_the_command_line(tmp_path, overlay):
    extra = tmp_path / "extra.yaml"
    extra.write_text(overlay)
    result = run_cli("--catalog", str(extra), "--data-dir", str(tmp_path / "data"), "run", "--dry-run", check=False)
    assert result.returncode == 2
    assert "params.masks.dilation_radus is not a parameter; did you mean masks.dilation_radius?" in result.stderr
