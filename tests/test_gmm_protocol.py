"""The motion masks' protocol (ggd_flow.motion.protocol), its catalogs, and what gmm_train tells a
user whose DAVIS is not where catalogs/davis.yaml points."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from ggd_flow.engine.catalog import load_catalog
from ggd_flow.engine.runner import Pipeline
from ggd_flow.errors import InputDataError
from ggd_flow.motion.protocol import (DAVIS_2016, MOVERS_TEST, MOVERS_VALIDATION, SPLITS, STATIC_TEST,
                                      STATIC_VALIDATION, TOY_TRAIN, TOY_VALIDATION, davis_folds, fold_composites)
from ggd_flow.motion.training_data import is_pasted, is_synthetic

ROOT = Path(__file__).resolve().parents[1]
DAVIS_CATALOG = ROOT / "catalogs" / "davis.yaml"
PROTOCOL_CATALOG = ROOT / "catalogs" / "masks_protocol.yaml"


def test_every_davis_sequence_is_tested_once_by_a_model_that_never_saw_it():
    folds = davis_folds()
    assert len(folds) == 7 and all(len(fold.test) == 2 for fold in folds)
    tested = [name for fold in folds for name in fold.test]
    assert sorted(tested) == sorted(f"davis_{name}" for name in DAVIS_2016)
    for fold in folds:
        assert not set(fold.test) & set(fold.validation) and not set(fold.test) & set(fold.train)
        assert not set(fold.validation) & set(fold.train)
        assert len(fold.test) + len(fold.validation) + len(fold.train) == 14
    with pytest.raises(ValueError, match="do not split into 4 equal folds"):
        davis_folds(folds=4)


def _paste_script():
    import importlib.util
    spec = importlib.util.spec_from_file_location("paste_sequences", ROOT / "benchmarks" / "paste_sequences.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_paste_catalog_is_the_scripts_and_reads_the_one_davis_root():
    paste = _paste_script()
    catalog_file = ROOT / "catalogs" / "davis_paste.yaml"
    assert catalog_file.read_text() == paste.catalog_text(), "rerun benchmarks/paste_sequences.py --catalog catalogs/davis_paste.yaml"
    entries = yaml.safe_load(catalog_file.read_text())["sequences"]
    assert len(entries) == 42 and all("path" not in entry for entry in entries.values())  # the root comes from davis.yaml
    catalog = load_catalog([ROOT / "catalog.yaml", DAVIS_CATALOG, catalog_file], data_dir=Path("/nonexistent"))
    for name, entry in entries.items():
        assert f"davis_{entry['sequence']}" in catalog.sequences and name == f"paste_{entry['sequence']}__{entry['paste']['objects'][0]}"
        assert 0.05 <= entry["paste"]["coverage"] <= 0.2


def test_a_fold_trains_only_on_composites_of_its_own_training_sequences():
    pairs = _paste_script().composite_pairs()
    assert len(pairs) == 42 == len(set(pairs)) and all(bg != obj for bg, obj in pairs)
    sources = {f"paste_{bg}__{obj}": frozenset({f"davis_{bg}", f"davis_{obj}"}) for bg, obj in pairs}
    for fold in davis_folds():
        kept = fold_composites(sources, fold.train)
        assert len(kept) >= 20, "each fold keeps about two composites per real training sequence"
        for name in kept:
            assert sources[name] <= set(fold.train)
        unseen = set(fold.test) | set(fold.validation)
        assert all(not (used & unseen) for name, used in sources.items() if name in kept)
        assert all(used & unseen for name, used in sources.items() if name not in kept)
    assert fold_composites({"a": frozenset({"davis_dog"}), "b": frozenset()}, ["davis_dog", "davis_cows"]) == ["a"]


def test_validation_and_test_share_no_sequence_and_exist_in_the_catalogs():
    validation = set(STATIC_VALIDATION) | set(MOVERS_VALIDATION)
    test = set(STATIC_TEST) | set(MOVERS_TEST)
    assert not validation & test
    assert SPLITS["validation"] == (STATIC_VALIDATION, MOVERS_VALIDATION)
    catalog = load_catalog([ROOT / "catalog.yaml", DAVIS_CATALOG, PROTOCOL_CATALOG], data_dir=ROOT / "data")
    names = set(validation | test | set(TOY_TRAIN) | set(TOY_VALIDATION))
    assert names <= set(catalog.sequences)
    assert not test & set(catalog.params["gmm"]["train_sequences"] + catalog.params["gmm"]["val_sequences"])
    for name in STATIC_VALIDATION + STATIC_TEST:
        entry = catalog.sequences[name]
        assert entry["source"] == "tum" or entry["movers"] == 0, name


def test_the_protocols_toy_seeds_are_used_nowhere_else():
    """The static toy scenes' seeds appear in no other catalog, test or benchmark: no decision saw them."""
    entries = yaml.safe_load(PROTOCOL_CATALOG.read_text())["sequences"]
    seeds = {entry["seed"] for name, entry in entries.items() if name.startswith("toy_static")}
    assert seeds == {401, 402, 501, 502, 503}
    others = [p for folder in ("catalogs", "tests", "benchmarks") for p in (ROOT / folder).rglob("*")
              if p.suffix in (".yaml", ".py") and p not in (PROTOCOL_CATALOG, Path(__file__).resolve())]
    for path in others + [ROOT / "catalog.yaml"]:
        text = path.read_text()
        for seed in seeds:
            assert not re.search(rf"seed\s*[:=]\s*{seed}\b", text), (path, seed)


def test_davis_root_is_one_setting():
    """All 14 DAVIS entries take their path from the one '&davis_root' anchor."""
    text = DAVIS_CATALOG.read_text()
    assert text.count("path: &davis_root ") == 1 and text.count("path: *davis_root,") == 13
    entries = yaml.safe_load(text)["sequences"]
    davis = {name: entry for name, entry in entries.items() if entry["source"] == "davis"}
    assert {entry["sequence"] for entry in davis.values()} == set(DAVIS_2016)
    assert len({entry["path"] for entry in davis.values()}) == 1


def test_gmm_train_without_davis_says_what_to_get_and_where_to_set_it(tmp_path):
    moved = tmp_path / "davis.yaml"
    moved.write_text(DAVIS_CATALOG.read_text().replace("../../shared/data/davis2016", str(tmp_path / "no_davis")))
    pipeline = Pipeline(load_catalog([ROOT / "catalog.yaml", moved], data_dir=tmp_path / "data"))
    with pytest.raises(InputDataError) as error:
        pipeline.plan(stage="gmm_train")
    message = str(error.value)
    lines = [line for line in message.splitlines() if line.strip().startswith("gmm_train:")]
    assert len(lines) == 1, message  # one message for the 14 sequences, not one each
    assert "davischallenge.org/davis2016" in lines[0] and "davischallenge.org/davis2017" in lines[0]
    assert f"'&davis_root' line of {moved}" in lines[0]
    assert str(tmp_path / "no_davis" / "JPEGImages" / "480p" / "bmx-trees") in lines[0] and "13 more" in lines[0]


def test_gmm_train_with_davis_in_place_plans(shared_dir, tmp_path):
    pipeline = Pipeline(load_catalog([ROOT / "catalog.yaml", DAVIS_CATALOG], data_dir=tmp_path / "data"))
    plan, _ = pipeline.plan(stage="gmm_train")
    assert ("gmm_train", None) in [step.key for step in plan]


def test_gmm_train_with_composites_checks_their_davis_root_and_draws_them_as_composites(tmp_path):
    moved = tmp_path / "davis.yaml"
    moved.write_text(DAVIS_CATALOG.read_text().replace("../../shared/data/davis2016", str(tmp_path / "no_davis")))
    split = tmp_path / "split.yaml"
    split.write_text(yaml.safe_dump({"params": {"gmm": {"train_sequences": ["paste_camel__dog"], "val_sequences": ["toy_val_1"]}}}))
    catalog = load_catalog([ROOT / "catalog.yaml", moved, ROOT / "catalogs" / "davis_paste.yaml", split], data_dir=tmp_path / "data")
    with pytest.raises(InputDataError, match=re.escape(str(tmp_path / "no_davis" / "JPEGImages" / "480p" / "camel"))):
        Pipeline(catalog).plan(stage="gmm_train")  # the composite's root is its background's: one setting
    assert is_pasted(catalog.sequences["paste_camel__dog"]) and not is_synthetic(catalog.sequences["paste_camel__dog"])
    assert not is_pasted(catalog.sequences["davis_camel"]) and not is_pasted(catalog.sequences["toy_val_1"])
