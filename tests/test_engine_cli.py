"""The engine through the real command line: crash safety, the lock, dask, status/show/list."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, TESTS_DIR, run_cli


def cli(catalog: Path, *args: str, **kwargs):
    return run_cli("--base-catalog", str(catalog), *args, **kwargs)


def start_cli(catalog: Path, *args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS_DIR), str(ROOT)]), GGD_FLOW_PROGRESS="0")
    return subprocess.Popen(
        [sys.executable, "-m", "ggd_flow.cli", "--base-catalog", str(catalog), *args],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def assert_trusted_artifacts_are_complete(data_dir: Path, frames: dict[str, int], value: int) -> None:
    """Whatever has a manifest must be complete and match it."""
    import zarr

    for seq, count in frames.items():
        manifest = data_dir / "manifests" / "make" / f"{seq}.json"
        if not manifest.exists():
            continue
        numbers = zarr.open(str(data_dir / "numbers" / f"{seq}.zarr"), mode="r")
        recorded = json.loads(manifest.read_text())["components"]["params"]["make"]["value"]
        expected = recorded + np.arange(count)[:, None].repeat(4, axis=1)
        assert np.array_equal(numbers[:], expected), f"{seq}: a trusted artifact is incomplete"


def test_sigkill_at_any_moment_leaves_previous_or_nothing(fake_catalog):
    data_dir = fake_catalog.parent / "data"
    frames = {"alpha": 5, "beta": 3}
    args = ("--params", "make.sleep_s=0.05", "run", "--to", "double")
    for delay in (0.4, 0.7, 0.9, 1.1, 1.3):
        proc = start_cli(fake_catalog, *args)
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert_trusted_artifacts_are_complete(data_dir, frames, 10)
    cli(fake_catalog, *args)
    assert_trusted_artifacts_are_complete(data_dir, frames, 10)
    assert not list(data_dir.rglob(".tmp-*")) and not list(data_dir.rglob(".old-*"))
    status = cli(fake_catalog, "--params", "make.sleep_s=0.05", "status").stdout
    assert "make    alpha     fresh" in status and "double  beta      fresh" in status
    # A killed re-run with a new parameter keeps the previous complete artifact.
    proc = start_cli(fake_catalog, "--params", "make.sleep_s=0.2", "--params", "make.value=50", "run", "--only", "make")
    time.sleep(1.0)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert_trusted_artifacts_are_complete(data_dir, frames, 10)
    assert "fresh" in cli(fake_catalog, "--params", "make.sleep_s=0.05", "status", "--seq", "alpha").stdout


def test_lock_refuses_or_waits(fake_catalog):
    # The first run sleeps 2.4 s in all, longer than the refused run's start-up on a loaded machine.
    first = start_cli(fake_catalog, "--params", "make.sleep_s=0.3", "run", "--stage", "make")
    lock = fake_catalog.parent / "data" / ".ggd-flow.lock"
    deadline = time.time() + 20
    while time.time() < deadline and not (lock.exists() and "pid" in lock.read_text()):
        time.sleep(0.05)
    refused = cli(fake_catalog, "--params", "make.sleep_s=0.3", "run", "--lock-wait", "0", check=False)
    assert refused.returncode == 2 and "in use by pid" in refused.stderr
    waited = cli(fake_catalog, "--params", "make.sleep_s=0.3", "run", "--stage", "make")
    assert "waiting for the lock" in waited.stderr
    assert first.wait(30) == 0
    assert "everything is up to date" in waited.stdout


def read_results(data_dir: Path) -> tuple[int, list]:
    import zarr

    total = json.loads((data_dir / "total.json").read_text())["total"]
    arrays = [zarr.open(str(data_dir / "doubled" / f"{s}.zarr"), mode="r")[:].tolist() for s in ("alpha", "beta")]
    return total, arrays


def test_dask_local_cluster_matches_sequential(fake_catalog, tmp_path):
    cli(fake_catalog, "--data-dir", str(tmp_path / "seq"), "run")
    out = cli(fake_catalog, "--data-dir", str(tmp_path / "dask"), "run", "--workers", "2")
    assert "done: 5 step(s)" in out.stdout
    assert read_results(tmp_path / "seq") == read_results(tmp_path / "dask")
    assert "everything is up to date" in cli(fake_catalog, "--data-dir", str(tmp_path / "dask"), "run").stdout


def test_dask_failure_is_reported(fake_catalog, tmp_path):
    out = cli(fake_catalog, "--data-dir", str(tmp_path / "d"), "--params", "make.fail_at=1", "run", "--workers", "2", check=False)
    assert out.returncode == 1
    assert "stage 'make' failed for sequence" in out.stderr and "at frame 1" in out.stderr


def test_existing_dask_scheduler_and_worker(fake_catalog, tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS_DIR), str(ROOT)]), GGD_FLOW_PROGRESS="0")
    bin_dir = Path(sys.executable).parent
    scheduler_file = tmp_path / "scheduler.json"
    scheduler = subprocess.Popen(
        [str(bin_dir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
         "--scheduler-file", str(scheduler_file)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    worker = None
    try:
        deadline = time.time() + 60
        while not scheduler_file.exists() and time.time() < deadline:
            time.sleep(0.2)
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = subprocess.Popen(
            [str(bin_dir / "dask"), "worker", "--scheduler-file", str(scheduler_file), "--nthreads", "1",
             "--no-dashboard", "--host", "127.0.0.1"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        from dask.distributed import Client

        with Client(address, timeout=30) as client:
            client.wait_for_workers(1, timeout=60)
        cli(fake_catalog, "--data-dir", str(tmp_path / "seq"), "run")
        out = cli(fake_catalog, "--data-dir", str(tmp_path / "remote"), "run", "--scheduler", address)
        assert "done: 5 step(s)" in out.stdout
        assert read_results(tmp_path / "seq") == read_results(tmp_path / "remote")
    finally:
        for proc in (worker, scheduler):
            if proc is not None:
                proc.terminate()
                proc.wait(20)


def test_dry_run_status_show_list(fake_catalog, tmp_path):
    dry = cli(fake_catalog, "run", "--dry-run", "--seq", "beta").stdout
    assert "would run make[beta]: never run" in dry and "would run total" in dry
    assert not (fake_catalog.parent / "data" / "numbers").exists()
    cli(fake_catalog, "run")
    status = cli(fake_catalog, "--params", "double.factor=4", "status").stdout
    assert "double  alpha     stale    parameters changed: double.factor" in status
    assert "later   alpha     missing  not implemented yet" in status
    shown = cli(fake_catalog, "show", "numbers", "--seq", "alpha", "--frame", "1", "--png", str(tmp_path / "f.png")).stdout
    assert "shape (5, 4) dtype int64 chunks (1, 4)" in shown and "max 14" in shown
    assert (tmp_path / "f.png").exists()
    missing = cli(fake_catalog, "show", "numbers", check=False)
    assert missing.returncode == 2 and "add --seq NAME" in missing.stderr
    listing = cli(fake_catalog, "list").stdout
    assert "later      doubled -> later_out  [not implemented yet]" in listing
    bad = cli(fake_catalog, "run", "--stage", "nope", check=False)
    assert bad.returncode == 2 and "unknown stage 'nope'" in bad.stderr


def test_noop_rerun_and_status_do_not_import_heavy_libraries(fake_catalog):
    cli(fake_catalog, "run")
    probe = (
        "import sys, runpy; sys.argv = ['ggd-flow', '--base-catalog', sys.argv[1], 'run'];"
        "from ggd_flow.cli import main; main();"
        "heavy = [m for m in ('torch', 'zarr', 'dask', 'pyarrow', 'cv2') if m in sys.modules];"
        "print('HEAVY', heavy)"
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS_DIR), str(ROOT)]))
    out = subprocess.run([sys.executable, "-c", probe, str(fake_catalog)], env=env, capture_output=True, text=True, cwd=ROOT)
    assert "HEAVY []" in out.stdout, out.stdout + out.stderr
