"""The allocator setting the engine applies before a step (ggd_flow.engine.memory)."""

from __future__ import annotations

import sys

import pytest

from ggd_flow.engine import memory


@pytest.fixture
def fresh(monkeypatch):
    monkeypatch.setattr(memory, "_applied", None)
    return memory


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mallopt is glibc's")
def test_applies_once_on_glibc(fresh, monkeypatch):
    monkeypatch.delenv("GGD_FLOW_SYSTEM_MALLOC", raising=False)
    assert fresh.keep_freed_memory() is True
    monkeypatch.setenv("GGD_FLOW_SYSTEM_MALLOC", "1")
    assert fresh.keep_freed_memory() is True  # decided once per process


def test_opt_out_leaves_the_allocator(fresh, monkeypatch):
    monkeypatch.setenv("GGD_FLOW_SYSTEM_MALLOC", "1")
    assert fresh.keep_freed_memory() is False


def test_without_mallopt_nothing_is_set(fresh, monkeypatch):
    monkeypatch.delenv("GGD_FLOW_SYSTEM_MALLOC", raising=False)

    def no_libc(*_args, **_kwargs):
        raise OSError("no C library")

    monkeypatch.setattr(memory.ctypes, "CDLL", no_libc)
    assert fresh.keep_freed_memory() is False


def test_a_step_runs_under_it(fake_catalog, monkeypatch):
    from ggd_flow.engine.catalog import load_catalog
    from ggd_flow.engine.parallel import run_sequential
    from ggd_flow.engine.runner import Pipeline

    calls = []
    monkeypatch.setattr("ggd_flow.engine.runner.keep_freed_memory", lambda: calls.append(1) or True)
    pipeline = Pipeline(load_catalog([fake_catalog], [], fake_catalog.parent / "data"))
    plan, _ = pipeline.plan()
    run_sequential(pipeline, plan)
    assert len(calls) == len(plan), "every step runs under the allocator setting"
