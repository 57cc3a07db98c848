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
    # The hints carry the invocation's catalogs, so they paste as they are.
    assert f"ggd-flow --base-catalog {fake_catalog} status" in out
    assert f"ggd-flow --base-catalog {fake_catalog} show doubled --seq alpha" in out


def test_end_of_run_points_at_the_evaluation_tables(tmp_path):
    from ggd_flow.cli import _next_steps

    catalog = SimpleNamespace(data_dir=tmp_path, datasets={"metrics": {"filepath": "07_eval/{seq}.parquet"}})
    stages = {"evaluate": SimpleNamespace(outputs=("metrics",))}
    plan = [SimpleNamespace(key=("evaluate", "s1"))]
    out = _next_steps(SimpleNamespace(catalog=catalog, stages=stages), plan)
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
    assert "params.masks.dilation_radus is not a parameter; did you mean 'masks.dilation_radius'?" in result.stderr


# -- bad input is refused before anything runs (exit 2, one line naming the key, the value, what is allowed) ---------
def _main(capsys, *argv: str) -> tuple[int, str, str]:
    from ggd_flow.cli import main

    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.parametrize("override, line", [
    ("masks.dilation_radius=three", "masks.dilation_radius is 'three'; it must be an integer >= 0 (set: masks.dilation_radius in --params)"),
    ("masks.dilation_radius=[1, 2]", "masks.dilation_radius is [1, 2]; it must be an integer >= 0"),
    ("masks.dilation_radius=-1", "masks.dilation_radius is -1; it must be an integer >= 0"),
    ("features.backbone=alike-x", "features.backbone is 'alike-x'; allowed: one of alike-t, alike-n, alike-l, dinov2_vits14"),
    ("flow.dis_preset=slow", "flow.dis_preset is 'slow'; allowed: one of ultrafast, fast, medium (set in --params)"),
    ("ingest.resolution=abc", "params.ingest.resolution: resolution must be the long side in pixels (e.g. 320), [height, width], "
                              "or null for the original size; got 'abc'"),
    ("tracking.window=x", "tracking.window is 'x'; it must be a whole number >= 1"),
])
def test_a_bad_parameter_value_is_refused_by_dry_run(capsys, tmp_path, override, line):
    code, out, err = _main(capsys, "--data-dir", str(tmp_path), "--params", override, "run", "--dry-run")
    assert code == 2 and "would run" not in out
    assert err.startswith("error: bad parameter value(s); nothing was run:\n") and line in err


def test_bad_values_of_the_whole_plan_are_named_at_once_and_nothing_runs(capsys, tmp_path):
    extra = tmp_path / "mine.yaml"
    extra.write_text("extend: true\nsequences:\n  own_toy: {source: toy, frames: 4, params: {flow: {seed: -3}}}\n")
    code, _, err = _main(capsys, "--catalog", str(extra), "--data-dir", str(tmp_path / "data"),
                         "--params", "features.device=gpu", "run")
    assert code == 2
    assert "features.device is 'gpu'; allowed: one of cpu, cuda (set in --params)" in err
    assert "flow.seed is -3; allowed: a whole number >= 0 (set in sequence own_toy)" in err
    assert not (tmp_path / "data" / "manifests").exists() and not (tmp_path / "data" / "02_frames").exists()


def test_a_missing_sequence_path_is_refused_by_dry_run_naming_the_catalog(capsys, tmp_path):
    extra = tmp_path / "mine.yaml"
    extra.write_text("sequences:\n  desk: {source: tum, path: nowhere/desk}\n  clip: {source: video, path: clip.mp4, camera: auto}\n")
    code, out, err = _main(capsys, "--catalog", str(extra), "--data-dir", str(tmp_path / "data"), "run", "--dry-run")
    assert code == 2 and "would run" not in out
    assert f"ingest[desk]: {extra}: path {tmp_path / 'nowhere' / 'desk'} is not an existing folder; fix 'path:' of sequence 'desk'" in err
    assert f"ingest[clip]: {extra}: path {tmp_path / 'clip.mp4'} is not an existing video file" in err


@pytest.mark.parametrize("entry, words", [
    ("{source: tum, pth: /x}", "catalog sequence 's': key 'pth' is not used by source 'tum'; allowed keys: camera, path, "
                               "resolution, source; did you mean 'path'?"),
    ("{source: images, path: /x, camra: freiburg1}", "catalog sequence 's': key 'camra' is not used by source 'images'; "
                                                     "allowed keys: camera, fps, path, resolution, source; did you mean 'camera'?"),
])
def test_catalog_messages_name_the_file_and_the_unknown_key(capsys, tmp_path, entry, words):
    extra = tmp_path / "mine.yaml"
    extra.write_text(f"sequences:\n  s: {entry}\n")
    code, _, err = _main(capsys, "--catalog", str(extra), "--data-dir", str(tmp_path / "data"), "status")
    assert code == 2 and f"error: {extra}: {words}" in err


def test_a_generated_toy_with_a_misspelled_option_names_its_catalog_file(capsys, tmp_path):
    extra = tmp_path / "mine.yaml"
    extra.write_text("sequences:\n  s: {source: toy, frames: 4, moverz: 2}\n")
    code, _, err = _main(capsys, "--catalog", str(extra), "--data-dir", str(tmp_path / "data"), "run", "--dry-run")
    assert code == 2 and f"ingest[s]: {extra}: unknown key(s) ['moverz'] in catalog sequence 's' (toy options)" in err
    assert "did you mean 'movers'?" in err


def test_status_of_an_own_catalog_shows_the_idle_training_stage_as_on_demand(capsys, tmp_path):
    raw = tmp_path / "raw"
    raw.mkdir()
    extra = tmp_path / "mine.yaml"
    extra.write_text(f"sequences:\n  desk: {{source: tum, path: {raw}}}\n")
    code, out, _ = _main(capsys, "--catalog", str(extra), "--data-dir", str(tmp_path / "data"), "status")
    assert code == 0 and " error " not in out
    row = next(line for line in out.splitlines() if line.startswith("gmm_train"))
    assert "on demand" in row and "not run unless asked for" in row and "toy_walker" in row
    # Asked for (the masks read a trained model), the step that needs it shows the error.
    code, out, _ = _main(capsys, "--catalog", str(extra), "--data-dir", str(tmp_path / "data"), "--params", "masks.model=trained", "status")
    assert next(line for line in out.splitlines() if line.startswith("masks")).split()[2] == "error"


def test_hints_in_messages_paste_as_they_are(fake_catalog):
    data_dir = fake_catalog.parent / "my data"
    given = ["--base-catalog", str(fake_catalog), "--data-dir", str(data_dir), "--params", "make.value=3"]
    refused = run_cli(*given, "run", "--only", "double", "--seq", "alpha", check=False)
    assert refused.returncode == 2
    hint = refused.stderr.split("build what it needs with: ", 1)[1].strip()
    assert hint == " ".join(shlex.quote(w) for w in ["ggd-flow", *given, "run", "--stage", "double", "--seq", "alpha"])
    run_cli(*shlex.split(hint)[1:])
    assert (data_dir / "manifests" / "double" / "alpha.json").exists()
    missing = run_cli(*given, "show", "total", check=False)
    assert missing.returncode == 2 and f"build it with: ggd-flow {shlex.join(given)} run --stage total" in missing.stderr


def test_dask_start_up_lines_only_with_verbose(fake_catalog, tmp_path):
    quiet = run_cli("--base-catalog", str(fake_catalog), "--data-dir", str(tmp_path / "q"), "run", "--workers", "2")
    assert "done: 5 step(s)" in quiet.stdout and "INFO" not in quiet.stderr and "distributed" not in quiet.stderr
    loud = run_cli("--base-catalog", str(fake_catalog), "--data-dir", str(tmp_path / "v"), "-v", "run", "--workers", "2")
    assert "distributed.scheduler" in loud.stderr


# -- show: a group over its frame, small grids enlarged, what a PNG encodes ------------------------------------------
@pytest.fixture
def shown_data(tmp_path):
    """Synthetic artifacts of sequence toy_walker at the default catalog's paths: 3 frames of 120x160."""
    import numpy as np

    from ggd_flow.zarr_arrays import create_zarr_array

    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (3, 120, 160, 3), dtype=np.uint8)
    create_zarr_array(tmp_path / "02_frames/toy_walker/frames.zarr", None, frames.shape, "uint8")[:] = frames
    mask = np.zeros((3, 120, 160), bool)
    mask[:, 40:80, 60:100] = True
    create_zarr_array(tmp_path / "04_masks/toy_walker.zarr", "mask", mask.shape, "bool")[:] = mask
    create_zarr_array(tmp_path / "04_masks/toy_walker.zarr", "prob", mask.shape, "float32")[:] = mask * 0.9
    create_zarr_array(tmp_path / "03_features/toy_walker.zarr", None, (3, 8, 11, 16), "float16")[:] = rng.normal(size=(3, 8, 11, 16))
    flow = np.zeros((3, 120, 160, 2), np.float16)
    flow[..., 0] = 3.0
    flow[:, 0, 0] = (3.0, 4.0)
    create_zarr_array(tmp_path / "03_flow/toy_walker.zarr", "flow", flow.shape, "float16", {"units": "pixels"})[:] = flow
    render = np.full(frames.shape, 200, np.uint8)
    create_zarr_array(tmp_path / "06_map/toy_walker/renders.zarr", "rgb", frames.shape, "uint8")[:] = render
    create_zarr_array(tmp_path / "06_map/toy_walker/renders.zarr", "depth", mask.shape, "float32")[:] = 2.0
    return tmp_path, frames, mask


def _png(path: Path):
    import cv2

    return cv2.imread(str(path))[..., ::-1]


def test_show_a_masks_group_draws_the_mask_over_the_frame(capsys, shown_data, tmp_path):
    data_dir, frames, mask = shown_data
    out = tmp_path / "m.png"
    code, printed, _ = _main(capsys, "--data-dir", str(data_dir), "show", "masks", "--seq", "toy_walker", "--frame", "1", "--png", str(out))
    assert code == 0 and "with masks/mask (True) tinted red" in printed
    image = _png(out).astype(int)
    assert image.shape == frames.shape[1:]
    assert (image[~mask[1]] == frames[1][~mask[1]]).all()
    assert (abs(image[mask[1]] - (frames[1][mask[1]] + [255, 0, 0]) / 2) <= 1).all()


def test_show_enlarges_patch_grids_and_says_what_a_flow_png_encodes(capsys, shown_data, tmp_path):
    data_dir, _, _ = shown_data
    code, printed, _ = _main(capsys, "--data-dir", str(data_dir), "show", "features", "--seq", "toy_walker", "--frame", "0",
                             "--png", str(tmp_path / "f.png"))
    assert code == 0 and "first 3 principal components of the 16 channels" in printed and "enlarged 24x, nearest neighbour" in printed
    image = _png(tmp_path / "f.png")
    assert image.shape == (8 * 24, 11 * 24, 3) and (image[:24, :24] == image[0, 0]).all()
    code, printed, _ = _main(capsys, "--data-dir", str(data_dir), "show", "flow/flow", "--seq", "toy_walker", "--frame", "2",
                             "--png", str(tmp_path / "fl.png"))
    assert "magnitude of the 2 components (e.g. dx, dy): black = 0, white = 5 pixels, linear" in printed
    image = _png(tmp_path / "fl.png")
    assert image.shape == (120, 160, 3) and image[0, 0, 0] == 255 and image[5, 5, 0] == 153  # 3 / 5 of white


def test_show_renders_puts_the_render_beside_its_frame(capsys, shown_data, tmp_path):
    data_dir, frames, _ = shown_data
    code, printed, _ = _main(capsys, "--data-dir", str(data_dir), "show", "renders", "--seq", "toy_walker", "--frame", "2",
                             "--png", str(tmp_path / "r.png"))
    assert code == 0 and "left" in printed and "right" in printed and "renders.zarr/rgb" in printed
    image = _png(tmp_path / "r.png")
    assert image.shape == (120, 320, 3)
    assert (image[:, :160] == frames[2]).all() and (image[:, 160:] == 200).all()
    code, _, err = _main(capsys, "--data-dir", str(data_dir), "show", "renders", "--seq", "toy_walker", "--frame", "3", "--png", "x.png")
    assert code == 2 and "--frame 3 is out of range" in err
