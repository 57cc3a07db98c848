"""Loading, merging, validating and resolving the catalog (``catalog.yaml`` plus extra files).

The catalog has three sections: ``sequences`` (name -> source entry), ``datasets`` (name -> type
and filepath pattern) and ``params`` (stage parameters). Extra files are merged over the default
one: ``datasets`` and ``params`` merge key by key; ``sequences`` is replaced unless the extra file
says ``extend: true``. Relative dataset filepaths are resolved against the data directory.

The catalog knows nothing of the domain: the pipeline module (``pipeline:``, default ``stages``)
checks each sequence entry (making its relative paths absolute against the folder of the file that
declares it) and adds its dataset types; see :mod:`ggd_flow.engine.hooks`.
"""

from __future__ import annotations

import copy
import fnmatch
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ggd_flow.engine.datasets import Dataset
from ggd_flow.engine.hooks import PipelineHooks, pipeline_hooks
from ggd_flow.config import did_you_mean, parameter_leaves
from ggd_flow.errors import CatalogError

SECTIONS = ("sequences", "datasets", "params", "extend", "pipeline")
_REFERENCE = re.compile(r"\$\{([^}]+)\}")
_SEQ_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_MISSING = object()


def default_catalog_path() -> Path:
    """``$GGD_FLOW_CATALOG``, else ``./catalog.yaml``, else the project's own ``catalog.yaml``."""
    if os.environ.get("GGD_FLOW_CATALOG"):
        return Path(os.environ["GGD_FLOW_CATALOG"])
    local = Path.cwd() / "catalog.yaml"
    if local.exists():
        return local
    return Path(__file__).resolve().parents[2] / "catalog.yaml"


def lookup(tree: dict, dotted: str, default: Any = ..., where: str = "parameters") -> Any:
    """``lookup(params, "masks.dilation_radius")``; raises CatalogError when absent and no default."""
    node: Any = tree
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            if default is not ...:
                return default
            raise CatalogError(f"'{dotted}' is not defined in the {where}; add it under 'params:' in catalog.yaml")
        node = node[part]
    return node


def _set(tree: dict, dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node = tree
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value


def deep_merge(base: dict, over: dict) -> dict:
    """Recursive dict merge, ``over`` wins; returns a new dict."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def resolve_references(params: dict) -> dict:
    """Replace ``${a.b}`` references by the referenced values (whole-string references keep the type)."""

    def resolve_value(value: Any, trail: tuple[str, ...]) -> Any:
        if isinstance(value, dict):
            return {k: resolve_value(v, trail + (k,)) for k, v in value.items()}
        if isinstance(value, list):
            return [resolve_value(v, trail) for v in value]
        if not isinstance(value, str) or "${" not in value:
            return value
        here = ".".join(trail)
        whole = _REFERENCE.fullmatch(value)

        def target(key: str) -> Any:
            if key in stack:
                raise CatalogError(f"parameter '{here}' has a circular reference through '${{{key}}}'")
            found = lookup(params, key, _MISSING)
            if found is _MISSING:
                raise CatalogError(f"parameter '{here}' refers to '${{{key}}}', which is not defined under 'params:'")
            stack.append(key)
            try:
                return resolve_value(found, tuple(key.split(".")))
            finally:
                stack.pop()

        if whole:
            return target(whole.group(1))
        return _REFERENCE.sub(lambda m: str(target(m.group(1))), value)

    stack: list[str] = []
    return resolve_value(params, ())


def parse_override(text: str) -> tuple[str, Any]:
    """``"masks.dilation_radius=3"`` -> ("masks.dilation_radius", 3); the value is parsed as YAML."""
    if "=" not in text:
        raise CatalogError(f"--params '{text}' must look like key=value, e.g. --params masks.dilation_radius=3")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise CatalogError(f"--params '{text}' has an empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        raise CatalogError(f"--params '{text}': the value is not valid YAML ({exc})") from None
    return key, value


def _read_yaml(path: Path) -> dict:
    if not path.exists():
        raise CatalogError(f"catalog file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise CatalogError(f"catalog file {path} is not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise CatalogError(f"catalog file {path} must be a mapping with sections {', '.join(SECTIONS[:3])}")
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise CatalogError(f"catalog file {path}: unknown section(s) {unknown}; allowed: {list(SECTIONS)}")
    return data


def _check_sequence(name: str, entry: Any, origin: Path, hooks: PipelineHooks) -> dict:
    where = f"sequence '{name}' in {origin}"
    if not _SEQ_NAME.match(str(name)):
        raise CatalogError(f"{where}: names may use letters, digits, '_', '-' and '.', and start with a letter or digit")
    if not isinstance(entry, dict):
        raise CatalogError(f"{where} must be a mapping")
    if "params" in entry and not isinstance(entry["params"], dict):
        raise CatalogError(f"{where}: 'params' must be a mapping of parameter overrides")
    try:
        return hooks.sequence_entry(name, entry, origin.parent)
    except CatalogError as exc:
        raise CatalogError(f"{origin}: {exc}") from None


def _check_dataset(name: str, entry: Any, origin: Path, hooks: PipelineHooks) -> dict:
    where = f"dataset '{name}' in {origin}"
    if not isinstance(entry, dict) or "filepath" not in entry or "type" not in entry:
        raise CatalogError(f"{where} must be a mapping with 'type:' and 'filepath:'")
    if entry["type"] not in hooks.dataset_types:
        known = ", ".join(sorted(hooks.dataset_types))
        raise CatalogError(f"{where}: unknown type {entry['type']!r}; known types: {known} (pipeline '{hooks.module}')")
    return dict(entry)


@dataclass
class CatalogSpec:
    """What it takes to rebuild a Catalog elsewhere (a dask worker): picklable and small."""

    files: list[str]
    overrides: list[str] = field(default_factory=list)
    data_dir: str | None = None

    def load(self) -> "Catalog":
        return load_catalog([Path(f) for f in self.files], self.overrides, Path(self.data_dir) if self.data_dir else None)


@dataclass
class Catalog:
    """The merged, validated catalog."""

    sequences: dict[str, dict]
    datasets: dict[str, dict]
    params: dict
    """Global parameters with overrides applied and references resolved."""
    data_dir: Path
    spec: CatalogSpec
    pipeline: str = "stages"
    """Module whose ``load_stages()`` gives the stages (``pipeline:`` in the catalog)."""
    sequence_files: dict[str, Path] = field(default_factory=dict)
    """The catalog file that declares each sequence (for messages about it)."""

    @property
    def hooks(self) -> PipelineHooks:
        """What the pipeline module contributes: stages, dataset types, sequence check, thread hook."""
        return pipeline_hooks(self.pipeline)

    def select_sequences(self, patterns: list[str] | None) -> list[str]:
        """Sequence names matching any of the glob patterns (all when none given)."""
        if not patterns:
            return list(self.sequences)
        chosen = [name for name in self.sequences if any(fnmatch.fnmatchcase(name, p) for p in patterns)]
        for pattern in patterns:
            if not any(fnmatch.fnmatchcase(name, pattern) for name in self.sequences):
                raise CatalogError(f"--seq '{pattern}' matches no sequence; known: {', '.join(self.sequences) or 'none'}")
        return chosen

    def params_for(self, seq: str | None) -> dict:
        """Parameters for one sequence: the global ones with the sequence's ``params:`` merged over."""
        if seq is None or not self.sequences.get(seq, {}).get("params"):
            return self.params
        merged = deep_merge(self._raw_params, self.sequences[seq]["params"])
        for key, value in self._overrides:
            _set(merged, key, value)
        return resolve_references(merged)

    def dataset(self, name: str, seq: str | None) -> Dataset:
        """The dataset ``name`` for sequence ``seq`` (None for global datasets)."""
        if name not in self.datasets:
            raise CatalogError(f"dataset '{name}' is not declared under 'datasets:' in the catalog")
        entry = self.datasets[name]
        pattern = str(entry["filepath"])
        if "{seq}" in pattern:
            if seq is None:
                raise CatalogError(f"dataset '{name}' ({pattern}) is per sequence but was asked for without one")
            pattern = pattern.replace("{seq}", seq)
        params = self.params_for(seq)
        pattern = _REFERENCE.sub(lambda m: str(lookup(params, m.group(1), where=f"filepath of dataset '{name}'")), pattern)
        path = Path(os.path.expanduser(pattern))
        if not path.is_absolute():
            path = self.data_dir / path
        options = {k: v for k, v in entry.items() if k not in ("type", "filepath")}
        return self.hooks.dataset_types[entry["type"]](path, options)

    # Set by load_catalog; kept apart so per-sequence params merge before references resolve.
    _raw_params: dict = field(default_factory=dict, repr=False)
    _overrides: list = field(default_factory=list, repr=False)


def load_catalog(files: list[Path] | None = None, overrides: list[str] | None = None, data_dir: Path | None = None) -> Catalog:
    """Load the default catalog (first file) and merge extra files over it, then apply ``overrides``.

    ``files=None`` means just the default catalog. ``data_dir=None`` means ``data/`` next to the
    default catalog file.
    """
    files = [Path(f).resolve() for f in (files or [default_catalog_path()])]
    sequences: dict[str, dict] = {}
    sequence_files: dict[str, Path] = {}
    datasets: dict[str, dict] = {}
    raw_params: dict = {}
    contents = [_read_yaml(path) for path in files]
    pipeline = "stages"
    for data in contents:
        pipeline = str(data.get("pipeline", pipeline))
    hooks = pipeline_hooks(pipeline)
    for index, (path, data) in enumerate(zip(files, contents)):
        seqs = data.get("sequences") or {}
        if not isinstance(seqs, dict):
            raise CatalogError(f"catalog file {path}: 'sequences' must be a mapping of name -> entry")
        checked = {str(name): _check_sequence(str(name), entry, path, hooks) for name, entry in seqs.items()}
        if index == 0 or data.get("extend", False):
            sequences.update(checked)
        elif "sequences" in data:
            sequences = checked
        sequence_files.update({name: path for name in checked})
        for name, entry in (data.get("datasets") or {}).items():
            datasets[str(name)] = _check_dataset(str(name), entry, path, hooks)
        params = data.get("params") or {}
        if not isinstance(params, dict):
            raise CatalogError(f"catalog file {path}: 'params' must be a mapping")
        if index > 0:
            _check_known_parameters(params, raw_params, f"catalog file {path}")
        raw_params = deep_merge(raw_params, params)
    parsed = [parse_override(text) for text in overrides or []]
    for key, _ in parsed:
        if lookup(raw_params, key, _MISSING) is _MISSING:
            raise CatalogError(f"--params {key}: unknown parameter{_nearest_parameter(key, raw_params)}")
    with_overrides = copy.deepcopy(raw_params)
    for key, value in parsed:
        _set(with_overrides, key, value)
    for name, entry in sequences.items():
        for key in entry.get("params", {}):
            if key not in raw_params:
                raise CatalogError(f"sequence '{name}': params.{key} is not a parameter section; known: {', '.join(raw_params)}")
        _check_known_parameters(entry.get("params", {}), raw_params, f"sequence '{name}'")
    root = (data_dir if data_dir is not None else files[0].parent / "data").resolve()
    spec = CatalogSpec([str(f) for f in files], list(overrides or []), str(root))
    catalog = Catalog(sequences, datasets, resolve_references(with_overrides), root, spec, pipeline,
                      {name: sequence_files[name] for name in sequences})
    catalog._raw_params = raw_params
    catalog._overrides = parsed
    for name in sequences:
        catalog.params_for(name)  # surface bad per-sequence references at load time
    return catalog


def _check_known_parameters(params: dict, known: dict, where: str) -> None:
    """An overlay may only set parameters the default catalog declares: a misspelled key is refused, as on --params."""
    for key, _ in parameter_leaves(params) if params else []:
        if lookup(known, key, _MISSING) is _MISSING:
            raise CatalogError(f"{where}: params.{key} is not a parameter{_nearest_parameter(key, known)}")


def _nearest_parameter(key: str, known: dict) -> str:
    return did_you_mean(key, [k for k, _ in parameter_leaves(known)]) or "; see 'params:' in catalog.yaml for the known ones"


def parameter_sources(catalog: Catalog, seq: str | None = None) -> list[tuple[str, Any, str]]:
    """The effective parameters (for ``seq``, or the global ones) as (dotted key, value, source).

    The source is the last overlay that set the value: a catalog file's name, ``sequence S`` or
    ``--params``. Layers are replayed in the order :func:`load_catalog` and
    :meth:`Catalog.params_for` merge them; a non-mapping value replaces the whole subtree below it.
    """
    layers: list[tuple[str, dict]] = [(Path(f).name, _read_yaml(Path(f)).get("params") or {}) for f in catalog.spec.files]
    if seq is not None:
        if seq not in catalog.sequences:
            raise CatalogError(f"unknown sequence '{seq}'; known: {', '.join(catalog.sequences) or 'none'}")
        layers.append((f"sequence {seq}", catalog.sequences[seq].get("params") or {}))
    overrides: dict = {}
    for key, value in catalog._overrides:
        _set(overrides, key, value)
    layers.append(("--params", overrides))
    sources: dict[str, str] = {}
    for name, tree in layers:
        for dotted, _ in parameter_leaves(tree):
            if not dotted:
                continue
            for known in [k for k in sources if k.startswith(dotted + ".") or dotted.startswith(k + ".")]:
                del sources[known]  # a replaced subtree, or a scalar a mapping replaced
            sources[dotted] = name
    effective = catalog.params_for(seq)
    return [(dotted, value, sources.get(dotted, "?")) for dotted, value in parameter_leaves(effective) if dotted]
