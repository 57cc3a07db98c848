"""The whole method end to end: wall time and peak memory of every stage, from raw frames to the report.

    .venv/bin/python benchmarks/end_to_end.py [--cases toy 900 dask] [--data-dir data/end_to_end] [--params KEY=VALUE ...]

Cases (each in its own data directory under --data-dir, run from scratch unless already cached there):

* ``toy``: the default catalog (two 120-frame 240x320 toy sequences), one process, the README's ``ggd-flow run``;
* ``900``: one 900-frame 240x320 toy sequence (catalogs/end_to_end_long.yaml), one process;
* ``dask``: the default catalog's sequences plus two more toy seeds (catalogs/end_to_end.yaml) on a local dask
  cluster of 2 workers (``--workers 2``).

Per case it prints the total wall time of the run and a table per stage: the sum of the steps' wall times,
the largest peak resident memory of a step (from the manifests), and the goals of issue 16 (toy catalog < 5 min,
900 frames < 30 min, peak memory < 4 GiB). ``--params`` passes parameter overrides to every run (to time a setting
against the defaults). This machine's speed drifts by up to 2x within hours, so the benchmark also times a
1024^3 float32 matmul on one thread before and after the runs: compare wall times only between runs whose
reference agrees, or run the previous version right before (docs/performance.md).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASES = {
    "toy": ([], [], 300.0),
    "900": (["--catalog", str(ROOT / "catalogs" / "end_to_end_long.yaml")], [], 1800.0),
    "dask": (["--catalog", str(ROOT / "catalogs" / "end_to_end.yaml")], ["--workers", "2"], None),
}


def stage_table(data_dir: Path) -> dict[str, tuple[float, float, int]]:
    """``{stage: (sum of wall s, max peak MiB, steps)}`` from the manifests."""
    table: dict[str, tuple[float, float, int]] = {}
    for manifest in sorted((data_dir / "manifests").glob("*/*.json")):
        record = json.loads(manifest.read_text())
        wall, peak, steps = table.get(manifest.parent.name, (0.0, 0.0, 0))
        table[manifest.parent.name] = (wall + float(record.get("wall_s", 0.0)), max(peak, float(record.get("peak_rss_mb", 0.0))), steps + 1)
    return table


def matmul_ms(repeats: int = 20) -> float:
    """Fastest of ``repeats`` 1024^3 float32 matmuls on one thread: the machine's speed right now."""
    import torch
    from features import best_seconds  # benchmarks/features.py

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    a, b = torch.rand(1024, 1024), torch.rand(1024, 1024)
    seconds = best_seconds(lambda: a @ b, repeats, "wall")
    torch.set_num_threads(threads)
    return 1000 * seconds


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    parser.add_argument("--data-dir", type=Path, default=ROOT / "data" / "end_to_end")
    parser.add_argument("--params", nargs="+", default=[], metavar="KEY=VALUE", help="parameter overrides for every run")
    args = parser.parse_args()
    command = [str(ROOT / ".venv" / "bin" / "ggd-flow")] + [f"--params={override}" for override in args.params]
    reference_before = matmul_ms()
    for case in args.cases:
        catalogs, selection, goal = CASES[case]
        data_dir = args.data_dir / case
        started = time.perf_counter()
        subprocess.run(command + catalogs + ["--data-dir", str(data_dir), "run"] + selection, check=True, cwd=ROOT)
        wall = time.perf_counter() - started
        table = stage_table(data_dir)
        goal_text = f" (goal < {goal:.0f} s)" if goal else ""
        print(f"\n### {case}: {wall:.0f} s wall for this run{goal_text}; largest step peak {max(p for _, p, _ in table.values()):.0f} MiB (goal < 4096)")
        print("| stage | steps | wall s (sum over steps) | peak MiB (largest step) |")
        print("|---|---|---|---|")
        for stage, (stage_wall, peak, steps) in table.items():
            print(f"| {stage} | {steps} | {stage_wall:.0f} | {peak:.0f} |")
    print(f"\nreference: 1024^3 float32 matmul, one thread, fastest of 20: {reference_before:.1f} ms before the runs, "
          f"{matmul_ms():.1f} ms after")
    return 0


if __name__ == "__main__":
    sys.exit(main())
