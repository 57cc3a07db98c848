"""Engine behaviour on fake stages, in process: planning, caching, invalidation, failures."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ggd_flow.engine.catalog import load_catalog
from ggd_flow.engine.parallel import run_sequential
from ggd_flow.engine.runner import Pipeline, StepFailed
from ggd_flow.errors import CatalogError, MissingInputError, NotImplementedStageError


def make_pipeline(catalog_path, overrides=(), data_dir=None, extra=()):
    files = [catalog_path, *extra]
    return Pipeline(load_catalog(files, list(overrides), data_dir or catalog_path.parent / "data"))


def run(pipeline, **selection):
    plan, _ = pipeline.plan(**selection)
    run_sequential(pipeline, plan)
    return [step.key for step in plan]


def runs_log(pipeline):
    path = pipeline.catalog.data_dir / "runs.log"
    return path.read_text().splitlines() if path.exists() else []


def test_full_run_then_noop(fake_catalog):
    pipeline = make_pipeline(fake_catalog)
    done = run(pipeline)
    assert done == [("make", "alpha"), ("make", "beta"), ("double", "alpha"), ("double", "beta"), ("total", None)]
    total = json.loads((pipeline.catalog.data_dir / "total.json").read_text())["total"]
    assert total == 2 * (sum(10 + i for i in range(5)) * 4 + sum(10 + i for i in range(3)) * 4)
    again = make_pipeline(fake_catalog)
    assert run(again) == []
    assert len(runs_log(again)) == 5


def test_parameter_change_reruns_exactly_downstream(fake_catalog):
    run(make_pipeline(fake_catalog))
    changed = make_pipeline(fake_catalog, ["double.factor=3"])
    plan, _ = changed.plan()
    assert [s.key for s in plan] == [("double", "alpha"), ("double", "beta"), ("total", None)]
    assert "parameters changed: double.factor" in plan[0].reasons
    run_sequential(changed, plan)
    assert np.all(changed.catalog.dataset("doubled", "beta").load()[:] == 3 * np.array([[10] * 4, [11] * 4, [12] * 4]))


def test_per_sequence_param_affects_only_that_sequence(fake_catalog, tmp_path):
    run(make_pipeline(fake_catalog))
    extra = tmp_path / "extra.yaml"
    extra.write_text("extend: true\nsequences:\n  beta: {frames: 3, params: {double: {factor: 5}}}\n")
    plan, _ = make_pipeline(fake_catalog, extra=[extra]).plan()
    assert [s.key for s in plan] == [("double", "beta"), ("total", None)]


def test_sequence_entry_change_reruns_reader(fake_catalog, tmp_path):
    run(make_pipeline(fake_catalog))
    extra = tmp_path / "extra.yaml"
    extra.write_text("extend: true\nsequences:\n  alpha: {frames: 6}\n")
    plan, _ = make_pipeline(fake_catalog, extra=[extra]).plan()
    assert [s.key for s in plan] == [("make", "alpha"), ("double", "alpha"), ("total", None)]
    assert plan[0].reasons == ["sequence entry changed"]


def test_extra_catalog_replaces_sequences_unless_extend(fake_catalog, tmp_path):
    extra = tmp_path / "extra.yaml"
    extra.write_text("sequences:\n  gamma: {frames: 2}\n")
    assert list(make_pipeline(fake_catalog, extra=[extra]).catalog.sequences) == ["gamma"]


def test_stage_selection_modes(fake_catalog):
    pipeline = make_pipeline(fake_catalog)
    assert [s.key for s in pipeline.plan(stage="double", seqs=["al*"])[0]] == [("make", "alpha"), ("double", "alpha")]
    assert [s.key for s in pipeline.plan(to_stage="double", seqs=["beta"])[0]] == [("make", "beta"), ("double", "beta")]
    with pytest.raises(MissingInputError, match="numbers"):
        pipeline.plan(only="double")
    run(pipeline, stage="make")
    assert [s.key for s in pipeline.plan(only="double", seqs=["beta"])[0]] == [("double", "beta")]
    assert [s.key for s in pipeline.plan(from_stage="double")[0]] == [("double", "alpha"), ("double", "beta"), ("total", None)]


def test_force_reruns_selected_step_only(fake_catalog):
    pipeline = make_pipeline(fake_catalog)
    run(pipeline)
    plan, _ = pipeline.plan(stage="double", seqs=["alpha"], force=True)
    assert [(s.key, s.reasons) for s in plan] == [(("double", "alpha"), ["forced (--force)"])]


def test_placeholder_stage_is_skipped_or_refused(fake_catalog):
    pipeline = make_pipeline(fake_catalog)
    _, notes = pipeline.plan()
    assert notes == ["skipping stage 'later': not implemented yet"]
    with pytest.raises(NotImplementedStageError, match="later"):
        pipeline.plan(stage="later")


def test_failure_names_stage_sequence_frame_and_resume_command(fake_catalog):
    pipeline = make_pipeline(fake_catalog, ["make.fail_at=2"])
    with pytest.raises(StepFailed) as failure:
        run(pipeline)
    message = str(failure.value)
    assert "stage 'make' failed for sequence 'alpha' at frame 2" in message
    assert "ggd-flow run --stage make --seq alpha" in message
    assert not pipeline.catalog.dataset("numbers", "alpha").exists()
    assert not list((pipeline.catalog.data_dir / "numbers").glob(".tmp-*"))


def test_failed_rerun_keeps_previous_artifact(fake_catalog):
    run(make_pipeline(fake_catalog))
    failing = make_pipeline(fake_catalog, ["make.fail_at=1", "make.value=99"])
    with pytest.raises(StepFailed):
        run(failing, stage="make", seqs=["alpha"])
    kept = failing.catalog.dataset("numbers", "alpha").load()
    assert kept.attrs["value"] == 10 and int(kept[0, 0]) == 10
    assert make_pipeline(fake_catalog).plan()[0] == []


def test_outputs_without_manifest_are_not_trusted(fake_catalog):
    pipeline = make_pipeline(fake_catalog)
    run(pipeline)
    pipeline.manifest_path(("double", "beta")).unlink()
    state = make_pipeline(fake_catalog).state(("double", "beta"))
    assert state.status == "stale" and "without a manifest" in state.reasons[0]


def test_deleted_output_is_rebuilt(fake_catalog):
    pipeline = make_pipeline(fake_catalog)
    run(pipeline)
    import shutil

    shutil.rmtree(pipeline.catalog.dataset("doubled", "alpha").filepath)
    plan, _ = make_pipeline(fake_catalog).plan()
    assert [s.key for s in plan] == [("double", "alpha")]


def test_manifest_records_provenance(fake_catalog):
    pipeline = make_pipeline(fake_catalog)
    run(pipeline)
    manifest = pipeline.read_manifest(("double", "alpha"))
    assert manifest["counts"] == {"frames": 5}
    assert manifest["components"]["params"] == {"double": {"factor": 2}}
    assert manifest["components"]["inputs"]["numbers@alpha"] == pipeline.read_manifest(("make", "alpha"))["fingerprint"]
    assert manifest["wall_s"] >= 0 and manifest["peak_rss_mb"] > 0
    assert "numpy" in manifest["libraries"]


@pytest.mark.parametrize(
    "text, message",
    [
        ("sequences:\n  bad: {frames: 0}\n", r"bad\.yaml: sequence 'bad': 'frames' must be a positive whole number, got 0"),
        ("sequences:\n  bad: [1]\n", "sequence 'bad' in .*bad.yaml must be a mapping"),
        ("sequences:\n  bad: {params: 3}\n", "sequence 'bad'.*'params' must be a mapping"),
        ("datasets:\n  trajectory: {type: tum_trajectory, filepath: t.txt}\n", "unknown type 'tum_trajectory'; known types: .*numbers_text"),
        ("sequences:\n  'a/b': {frames: 1}\n", "sequence 'a/b'"),
        ("datasets:\n  numbers: {type: hdf5, filepath: x}\n", "dataset 'numbers'.*unknown type 'hdf5'"),
        ("params:\n  double: {factor: '${nope.key}'}\n", "double.factor.*nope.key"),
        ("stuff: 1\n", "unknown section"),
        ("sequences: [1, 2]\n", "'sequences' must be a mapping"),
        (": : :\n", "not valid YAML"),
    ],
)
def test_bad_catalog_names_entry(fake_catalog, tmp_path, text, message):
    extra = tmp_path / "bad.yaml"
    extra.write_text(text)
    with pytest.raises(CatalogError, match=message):
        make_pipeline(fake_catalog, extra=[extra])


def test_the_pipeline_module_supplies_the_domain(fake_catalog, tmp_path):
    """Sequence checks, dataset types and thread settings come from the pipeline module's hooks."""
    import fake_stages

    extra = tmp_path / "extra.yaml"
    extra.write_text("datasets:\n  listing: {type: numbers_text, filepath: listing.txt}\n")
    pipeline = make_pipeline(fake_catalog, extra=[extra])
    assert pipeline.catalog.sequences["alpha"] == {"frames": 5}  # no source kind needed
    listing = pipeline.catalog.dataset("listing", None)
    listing.save([3, 1])
    assert isinstance(listing, fake_stages.NumbersTextDataset) and listing.load() == [3, 1]
    fake_stages.THREADS_GIVEN.clear()
    pipeline.execute(("make", "alpha"))
    pipeline.execute(("make", "beta"), threads=3)
    assert fake_stages.THREADS_GIVEN == [0, 3]  # 0: the libraries' default, undoing an earlier step's setting


def test_unknown_pipeline_module_is_a_catalog_error(tmp_path):
    path = tmp_path / "catalog.yaml"
    path.write_text("pipeline: no_such_pipeline_module\n")
    with pytest.raises(CatalogError, match="pipeline module 'no_such_pipeline_module'.*cannot be imported"):
        load_catalog([path])


def test_bad_override_is_rejected(fake_catalog):
    with pytest.raises(CatalogError, match="unknown parameter"):
        make_pipeline(fake_catalog, ["double.factr=3"])
    with pytest.raises(CatalogError, match="key=value"):
        make_pipeline(fake_catalog, ["double.factor"])


def test_references_resolve_with_types(tmp_path):
    from ggd_flow.engine.catalog import resolve_references

    params = resolve_references({"a": {"x": 3, "name": "n"}, "b": {"y": "${a.x}", "z": "p-${a.name}"}})
    assert params["b"] == {"y": 3, "z": "p-n"}
    with pytest.raises(CatalogError, match="circular"):
        resolve_references({"a": "${b}", "b": "${a}"})


def test_data_dir_relocates_every_artifact(fake_catalog, tmp_path):
    pipeline = make_pipeline(fake_catalog, data_dir=tmp_path / "elsewhere")
    run(pipeline, stage="make", seqs=["beta"])
    assert (tmp_path / "elsewhere" / "numbers" / "beta.zarr").exists()


def test_on_demand_stage_runs_only_when_asked(fake_catalog):
    pipeline = make_pipeline(fake_catalog)
    assert all(step.key[0] != "audit" for step in pipeline.plan()[0])
    assert [s.key for s in pipeline.plan(stage="audit", seqs=["beta"])[0]] == [("make", "beta"), ("audit", "beta")]


def test_stale_reasons_group_changed_inputs_per_dataset():
    from ggd_flow.engine.runner import _differences

    old = {"inputs": {"features@a": "1", "features@b": "1", "flow@a": "1", "frames@a": "1"}}
    new = {"inputs": {"features@a": "2", "features@b": "2", "flow@a": "2", "frames@a": "1"}}
    assert _differences(old, new) == ["input 'features' changed (2 sequences)", "input 'flow' changed"]
    assert _differences(old, old) == ["fingerprint changed"]


def test_declared_parameters_of_the_whole_plan_are_checked_before_anything_runs(fake_catalog, tmp_path):
    extra = tmp_path / "seq.yaml"
    extra.write_text("extend: true\nsequences:\n  gamma: {frames: 2, params: {make: {sleep_s: -1}}}\n")
    pipeline = make_pipeline(fake_catalog, ["make.value=x", "double.factor=[2]"], extra=[extra])
    with pytest.raises(CatalogError) as info:
        pipeline.plan()
    assert str(info.value).splitlines() == [
        "bad parameter value(s); nothing was run:",
        "  make.value is 'x'; allowed: a whole number >= 0 (set in --params)",
        "  make.sleep_s is -1; allowed: a number >= 0 (set in sequence gamma)",
        "  double.factor is [2]; allowed: a number (set in --params)",
    ]
    assert runs_log(pipeline) == []
    # A step planned on its own is checked too (its context is where stage hooks first read parameters).
    with pytest.raises(CatalogError, match="make.value is 'x'"):
        pipeline.context(("make", "alpha"))


def test_source_file_fingerprint_follows_name_and_content_not_folder(tmp_path):
    """A moved checkout or a copied weight file is the same input; an edited one is not."""
    from ggd_flow.engine.fingerprint import FileHashCache

    hashes = FileHashCache(tmp_path / "cache.json")
    for folder in ("checkout", "moved/elsewhere"):
        (tmp_path / folder).mkdir(parents=True)
        (tmp_path / folder / "weights.pt").write_bytes(b"\x00weights")
        (tmp_path / folder / "licence.txt").write_text("BSD-3")
    original = hashes.files_hash([tmp_path / "checkout" / "weights.pt", tmp_path / "checkout" / "licence.txt"])
    moved = hashes.files_hash([tmp_path / "moved/elsewhere" / "licence.txt", tmp_path / "moved/elsewhere" / "weights.pt"])
    assert moved == original
    (tmp_path / "moved/elsewhere" / "weights.pt").write_bytes(b"\x00other")
    assert hashes.files_hash([tmp_path / "moved/elsewhere" / "weights.pt", tmp_path / "moved/elsewhere" / "licence.txt"]) != original
    assert hashes.files_hash([tmp_path / "checkout" / "missing.pt"]) != hashes.files_hash([tmp_path / "checkout" / "weights.pt"])
