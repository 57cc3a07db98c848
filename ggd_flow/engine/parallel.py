"""Running a plan: in this process, or across sequences on a dask.distributed cluster.

Steps are independent across sequences; dask receives one task per step with its upstream steps
as dependencies, so the order (and the results) match a sequential run.
"""

from __future__ import annotations

import logging
import os
import sys
import time

from ggd_flow.engine.runner import PlannedStep, Pipeline, StepFailed, execute_remote, step_label

log = logging.getLogger("ggd_flow")


def _report(index: int, total: int, step: PlannedStep, manifest: dict) -> None:
    counts = ", ".join(f"{k}={v}" for k, v in manifest.get("counts", {}).items() if isinstance(v, (int, float, str)))
    print(
        f"[{index}/{total}] {step_label(step.key)} done in {manifest['wall_s']:.1f}s, "
        f"peak {manifest['peak_rss_mb']:.0f} MiB" + (f" ({counts})" if counts else ""),
        flush=True,
    )
    for warning in manifest.get("warnings", []):
        print(f"warning: {step_label(step.key)}: {warning}", file=sys.stderr, flush=True)


def run_sequential(pipeline: Pipeline, plan: list[PlannedStep]) -> list[dict]:
    manifests = []
    try:
        for index, step in enumerate(plan, 1):
            print(f"[{index}/{len(plan)}] {step_label(step.key)}: {'; '.join(step.reasons)}", flush=True)
            manifest = pipeline.execute(step.key)
            _report(index, len(plan), step, manifest)
            manifests.append(manifest)
    finally:
        pipeline.file_hashes.flush()
    return manifests


def threads_per_worker(workers: int) -> int:
    """Threads per dask worker (for the pipeline's ``set_threads`` hook) so that workers together use the cores once."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def run_dask(pipeline: Pipeline, plan: list[PlannedStep], workers: int | None = None, scheduler: str | None = None) -> list[dict]:
    """Run ``plan`` on a local cluster of ``workers`` processes, or on the cluster at ``scheduler``."""
    from dask.distributed import Client, LocalCluster

    # The cluster's start-up and shutdown chatter only with -v; set after the import, which sets dask's own levels.
    if not log.isEnabledFor(logging.DEBUG):
        logging.getLogger("distributed").setLevel(logging.WARNING)
    pipeline.file_hashes.flush()  # workers read the same cache
    if scheduler:
        client = Client(scheduler, timeout=30)
        cluster = None
        n_workers = max(1, len(client.scheduler_info().get("workers", {})))
    else:
        n_workers = max(1, int(workers or 1))
        cluster = LocalCluster(
            n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=logging.WARNING
        )
        client = Client(cluster)
    threads = threads_per_worker(n_workers) if cluster is not None else 0
    try:
        planned = {step.key for step in plan}
        futures = {}
        for step in plan:
            deps = [futures[up] for _, up in pipeline.upstream(step.key) if up in planned]
            futures[step.key] = client.submit(
                execute_remote, pipeline.catalog.spec, step.key, threads, *deps,
                key=f"{step_label(step.key)}-{time.time_ns()}", pure=False, retries=0,
            )
            print(f"submitted {step_label(step.key)}: {'; '.join(step.reasons)}", flush=True)
        manifests = []
        for index, step in enumerate(plan, 1):
            try:
                manifest = futures[step.key].result()
            except StepFailed:
                for future in futures.values():
                    future.cancel()
                raise
            _report(index, len(plan), step, manifest)
            manifests.append(manifest)
        return manifests
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
