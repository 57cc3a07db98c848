"""The import rules of docs/ARCHITECTURE.md ("Import rules"), checked statically over every file.

Every ``import``/``from ... import`` anywhere in a file counts, inside functions and
``TYPE_CHECKING`` blocks too, and so do ``importlib.import_module("...")`` calls with a literal name.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "ggd_flow"

GLUE = ("ggd_flow.cli", "ggd_flow.pipeline")
"""Modules that wire the engine to the domain: they may import anything."""
SHARED = ("ggd_flow.errors", "ggd_flow.config", "ggd_flow.zarr_arrays")
"""Leaf modules every layer may use; from ggd_flow they import only ``ggd_flow.errors``."""
PACKAGE_ROOT = ("ggd_flow", "ggd_flow.__version__")
"""``ggd_flow/__init__.py`` holds only the version."""
ENGINE = "ggd_flow.engine"
ENGINE_NEVER_IMPORTS = ("torch", "stages")
ALGORITHMS_NEVER_IMPORT = (ENGINE, *GLUE, "stages")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(source: str, module: str, is_package: bool = False) -> list[tuple[int, str]]:
    """``(line, dotted name)`` of everything ``source`` (the text of ``module``) imports. ``from a import b``
    yields ``a`` and ``a.b`` (``b`` may be a submodule); relative imports are made absolute."""
    package = module if is_package else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            found.append((node.lineno, base))
            found += [(node.lineno, f"{base}.{alias.name}") for alias in node.names if alias.name != "*"]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if name in ("import_module", "__import__"):
                found.append((node.lineno, node.args[0].value))
    return found


def within(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def library_files() -> list[tuple[Path, str]]:
    files = sorted(PACKAGE.rglob("*.py"))
    assert files, f"no Python files under {PACKAGE}"
    return [(path, module_name(path)) for path in files]


def violations(rule) -> list[str]:
    out = []
    for path, module in library_files():
        for line, name in imported_modules(path.read_text(), module, path.name == "__init__.py"):
            why = rule(module, name)
            if why:
                out.append(f"{path.relative_to(ROOT)}:{line} imports {name}: {why}")
    return out


def engine_rule(module: str, name: str) -> str | None:
    """From ggd_flow the engine imports only itself, the shared leaves and the version: never
    ``geometry``, ``io``, ``features``, ``motion``, ``tracking``, ``mapping``, ``metrics``, ``toy`` or the
    glue; and never torch or the stages (it reaches them through the pipeline module's hooks)."""
    if not within(module, (ENGINE,)):
        return None
    if within(name, ENGINE_NEVER_IMPORTS):
        return "the engine never imports torch or the stages"
    if within(name, ("ggd_flow",)) and not within(name, (ENGINE, *SHARED)) and name not in PACKAGE_ROOT:
        return f"from ggd_flow the engine imports only {ENGINE}, {', '.join(SHARED)} and the version"
    return None


def algorithm_rule(module: str, name: str) -> str | None:
    """Algorithm packages (everything in ggd_flow but the engine, the glue and the shared leaves)
    never import the engine, the glue or the stages."""
    if within(module, (ENGINE, *GLUE, *SHARED)) or module in PACKAGE_ROOT:
        return None
    if within(name, ALGORITHMS_NEVER_IMPORT):
        return "algorithm packages never import the engine, the glue (cli, pipeline) or the stages"
    return None


def shared_rule(module: str, name: str) -> str | None:
    if not within(module, SHARED) and module not in PACKAGE_ROOT:
        return None
    if within(name, ("ggd_flow", "stages")) and not within(name, ("ggd_flow.errors",)):
        return "shared leaf modules import nothing from ggd_flow but ggd_flow.errors"
    return None


@pytest.mark.parametrize("rule", [engine_rule, algorithm_rule, shared_rule], ids=["engine", "algorithms", "shared"])
def test_import_rules_hold(rule):
    assert violations(rule) == []


def test_every_package_is_covered():
    """New packages (mapping, ...) fall under the algorithm rule without being listed."""
    modules = {module for _, module in library_files()}
    algorithms = {m for m in modules if not within(m, (ENGINE, *GLUE, *SHARED)) and m not in PACKAGE_ROOT}
    for expected in ("ggd_flow.geometry", "ggd_flow.geometry_torch", "ggd_flow.io.ingest", "ggd_flow.features.extract",
                     "ggd_flow.motion.gmm", "ggd_flow.tracking.tracker", "ggd_flow.metrics.masks", "ggd_flow.toy.render",
                     "ggd_flow.mapping"):
        assert expected in algorithms
    assert {"ggd_flow.engine.runner", "ggd_flow.engine.catalog", "ggd_flow.engine.hooks"} <= modules


SAMPLE = '''
import numpy
from ggd_flow import __version__
from . import stage
from ..io import poses
from ggd_flow import geometry
def late():
    import torch
    from ggd_flow.features.grid import patch_grid_shape
    importlib.import_module("stages.ingest")
'''


def test_the_checker_sees_every_kind_of_import():
    found = sorted(name for _, name in imported_modules(SAMPLE, "ggd_flow.engine.runner"))
    assert found == sorted([
        "numpy", "ggd_flow", "ggd_flow.__version__", "ggd_flow.engine", "ggd_flow.engine.stage", "ggd_flow.io", "ggd_flow.io.poses",
        "ggd_flow", "ggd_flow.geometry", "torch", "ggd_flow.features.grid", "ggd_flow.features.grid.patch_grid_shape", "stages.ingest",
    ])
    flagged = {name for name in found if engine_rule("ggd_flow.engine.runner", name)}
    assert flagged == {"ggd_flow.io", "ggd_flow.io.poses", "ggd_flow.geometry", "torch", "ggd_flow.features.grid",
                       "ggd_flow.features.grid.patch_grid_shape", "stages.ingest"}
    assert algorithm_rule("ggd_flow.io.ingest", "ggd_flow.engine.datasets") and not algorithm_rule("ggd_flow.io.ingest", "ggd_flow.zarr_arrays")
    assert algorithm_rule("ggd_flow.mapping.render", "stages") and not algorithm_rule("ggd_flow.pipeline", "ggd_flow.engine.datasets")
    assert shared_rule("ggd_flow.zarr_arrays", "ggd_flow.io.poses") and not shared_rule("ggd_flow.config", "ggd_flow.errors")
