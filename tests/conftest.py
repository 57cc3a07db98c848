import os
import subprocess
import sys
from pathlib import Path

import pytest

TESTS_DIR = Path(__file__).resolve().parent
ROOT = TESTS_DIR.parent
SHARED = ROOT.parent / "shared"
sys.path.insert(0, str(TESTS_DIR))


@pytest.fixture
def shared_dir() -> Path:
    if not SHARED.exists():
        pytest.skip("../shared is not present next to the project")
    return SHARED


@pytest.fixture(scope="module")
def one_torch_thread():
    """Test-sized solver systems are tiny: on two threads, thread start-up dominates (5.4 s against 0.4 s for one test)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def fake_catalog(tmp_path) -> Path:
    from fake_stages import CATALOG

    path = tmp_path / "catalog.yaml"
    path.write_text(CATALOG)
    return path


def run_cli(*args: str, cwd: Path | None = None, env_extra: dict | None = None, check: bool = True, **kwargs):
    """Run ``ggd-flow`` in a subprocess with the tests folder importable (for fake_stages)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS_DIR), str(ROOT), env.get("PYTHONPATH", "")])
    env["GGD_FLOW_PROGRESS"] = "0"
    env.update(env_extra or {})
    result = subprocess.run(
        [sys.executable, "-m", "ggd_flow.cli", *args], cwd=cwd or ROOT, env=env, capture_output=True, text=True, **kwargs
    )
    if check and result.returncode != 0:
        raise AssertionError(f"ggd-flow {' '.join(args)} failed ({result.returncode}):\n{result.stdout}\n{result.stderr}")
    return result
