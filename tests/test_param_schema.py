"""Every parameter of catalog.yaml has a declared type and range (ggd_flow/param_schema.py), and the
declarations agree with the modules whose choices they restate."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from ggd_flow.config import FLAG, TEXT, list_of, number, one_of, or_null, parameter_leaves, whole_number
from ggd_flow.engine.catalog import load_catalog
from ggd_flow.engine.runner import Pipeline
from ggd_flow.param_schema import KEYS, PARAMETERS, SECTIONS

ROOT = Path(__file__).resolve().parents[1]
CATALOG_PARAMS = yaml.safe_load((ROOT / "catalog.yaml").read_text())["params"]


@pytest.mark.parametrize("section", sorted(CATALOG_PARAMS))
def test_every_catalog_parameter_is_declared(section):
    undeclared = [key for key, _ in parameter_leaves(CATALOG_PARAMS[section], f"{section}.") if not PARAMETERS.declares(key)]
    assert not undeclared, (
        f"catalog.yaml's {undeclared} have no declared type and range: add '\"key\": <Allowed>' to KEYS in "
        "ggd_flow/param_schema.py, or the section's typed config to SECTIONS (see that module's docstring)")


def test_no_declaration_is_left_over():
    catalog_keys = {key for key, _ in parameter_leaves(CATALOG_PARAMS)}
    assert sorted(set(KEYS) - catalog_keys) == [] and set(SECTIONS) <= set(CATALOG_PARAMS)


def test_restated_choices_match_their_modules():
    from ggd_flow.features.extract import BACKBONE_NAMES, PRECISIONS
    from ggd_flow.motion.flow import DIS_PRESETS, EGO_MOTION_MODELS
    from ggd_flow.motion.training_config import REFINER_SELECTION
    from ggd_flow import param_schema

    assert param_schema.BACKBONES == BACKBONE_NAMES and param_schema.PRECISIONS == PRECISIONS
    assert param_schema.EGO_MOTION_MODELS == EGO_MOTION_MODELS and tuple(param_schema.FLOW_PRESETS) == tuple(DIS_PRESETS)
    assert param_schema.REFINER_SELECTION == REFINER_SELECTION


def test_the_default_catalog_passes_its_own_declarations(tmp_path):
    for extra in ([], [ROOT / "catalogs" / "ci.yaml"]):
        pipeline = Pipeline(load_catalog([ROOT / "catalog.yaml", *extra], data_dir=tmp_path))
        for name in pipeline.stages:
            for key in pipeline.steps_of(name, pipeline.catalog.sequences):
                assert pipeline.parameter_problems(key) == [], key


@pytest.mark.parametrize("allowed, good, bad", [
    (whole_number(0), [0, 7], [-1, 1.5, True, "3", None]),
    (whole_number(0, 4), [0, 4], [5]),
    (number(0, 1), [0, 0.5, 1], [-0.1, 1.5, float("nan"), False]),
    (number(above=0), [1e-9, 3], [0, -1, float("inf")]),
    (FLAG, [True, False], [0, "yes", None]),
    (one_of("cpu", "cuda"), ["cpu"], ["gpu", ["cpu"], None]),
    (or_null(whole_number(1)), [None, 2], [0]),
    (list_of(TEXT), [["a"], ["a", "b"]], [[], "a", [1], [""]]),
])
def test_declarations_accept_and_refuse(allowed, good, bad):
    assert all(allowed.test(value) for value in good)
    assert not any(allowed.test(value) for value in bad)
    assert allowed.problem("a.b", bad[0]) == f"a.b is {bad[0]!r}; allowed: {allowed.words}"


def test_problems_cover_keys_sections_and_replaced_subtrees():
    params = {"flow": {"dis_preset": "slow", "seed": 0}, "masks": {"model": "shipped", "dilation_radius": -1},
              "features": 3, "tracking": {"window": 12}}
    found = dict(PARAMETERS.problems(params, ("flow", "masks", "features.backbone", "features")))
    assert found["flow.dis_preset"] == "flow.dis_preset is 'slow'; allowed: one of ultrafast, fast, medium"
    assert "masks.dilation_radius is -1" in found["masks"]
    assert "features is 3; allowed: a mapping" in found["features"]
    # A leaf of a section checked whole is left to the stage that declares the section.
    assert PARAMETERS.problems({"tracking": {"window": "x"}}, ("tracking.window",)) == []
