"""Building typed dataclass configs from plain dicts (catalog blocks, checkpoint records), and the
vocabulary parameters are declared in (:class:`Allowed`, :class:`ParameterSchema`)."""

from __future__ import annotations

import difflib
import math
import os
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, TypeVar

from ggd_flow.errors import CatalogError

ConfigT = TypeVar("ConfigT")


def torch_hub_dir() -> Path:
    """``torch.hub.get_dir()`` without importing torch (planning a run must stay light): ``$TORCH_HOME/hub``, else
    ``$XDG_CACHE_HOME/torch/hub``, else ``~/.cache/torch/hub``. Official weights a user brings are looked for in
    its ``checkpoints`` folder, where torch and torchvision cache their downloads."""
    torch_home = os.environ.get("TORCH_HOME")
    if torch_home is None:
        torch_home = os.path.join(os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "torch")
    return Path(os.path.expanduser(torch_home)) / "hub"


def reject_unknown_keys(cls: type, values: dict[str, Any], where: str, error: type[Exception] = CatalogError,
                        ignore: frozenset[str] = frozenset()) -> None:
    """Raise ``error`` naming every key of ``values`` that is not a field of the dataclass ``cls`` (nor in ``ignore``),
    ``where`` it was found, the known keys and the nearest one."""
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known - ignore)
    if unknown:
        raise error(f"unknown key(s) {unknown} in {where}; known keys: {sorted(known)}{did_you_mean(unknown[0], known | ignore)}")


def did_you_mean(word: str, known: Iterable[str]) -> str:
    """``"; did you mean 'path'?"`` for the known word nearest to a misspelled ``word``; empty when none is near."""
    close = difflib.get_close_matches(str(word), sorted(known), n=1)
    return f"; did you mean '{close[0]}'?" if close else ""


def config_from_dict(cls: type[ConfigT], values: dict[str, Any], where: str, error: type[Exception] = CatalogError) -> ConfigT:
    """``cls(**values)``, but an unknown key raises ``error`` naming it, ``where`` it was found and the known keys."""
    reject_unknown_keys(cls, values, where, error)
    return cls(**values)


def require_numbers(config: Any, where: str, skip: tuple[str, ...] = ()) -> None:
    """Raise CatalogError unless every field of the dataclass ``config`` but those named in ``skip`` is
    an int or float (not a bool)."""
    for f in fields(config):
        if f.name in skip:
            continue
        value = getattr(config, f.name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise CatalogError(f"{where}.{f.name} is {value!r}; it must be a number (default {f.default})")


def parameter_leaves(tree: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """``{"a": {"b": 1}}`` -> [("a.b", 1)]; lists and empty mappings are leaves of their own."""
    if isinstance(tree, dict) and tree:
        out = []
        for key, value in tree.items():
            out += parameter_leaves(value, f"{prefix}{key}.")
        return out
    return [(prefix.rstrip("."), tree)]


# -- declaring parameters ------------------------------------------------------------------------
@dataclass(frozen=True)
class Allowed:
    """What one parameter may be: in words (for messages) and as a test of a value."""

    words: str
    """E.g. ``"a whole number >= 0"``, ``"one of cpu, cuda"``."""
    test: Callable[[Any], bool]

    def problem(self, key: str, value: Any) -> str | None:
        """``"masks.dilation_radius is 'three'; allowed: a whole number >= 0"``, or None when ``value`` is allowed."""
        return None if self.test(value) else f"{key} is {value!r}; allowed: {self.words}"


def _is_whole(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def whole_number(minimum: int | None = None, maximum: int | None = None) -> Allowed:
    """An int (not a bool) in ``[minimum, maximum]``."""
    words = "a whole number" + (f" >= {minimum}" if minimum is not None else "") + (f" <= {maximum}" if maximum is not None else "")
    return Allowed(words, lambda v: _is_whole(v) and (minimum is None or v >= minimum) and (maximum is None or v <= maximum))


def number(minimum: float | None = None, maximum: float | None = None, *, above: float | None = None) -> Allowed:
    """A finite int or float in ``[minimum, maximum]`` (and ``> above`` when given)."""
    bounds = [f"> {above:g}" if above is not None else "", f">= {minimum:g}" if minimum is not None else "",
              f"<= {maximum:g}" if maximum is not None else ""]
    words = " and ".join(b for b in bounds if b)
    return Allowed(f"a number {words}".strip(), lambda v: _is_real(v) and (above is None or v > above)
                   and (minimum is None or v >= minimum) and (maximum is None or v <= maximum))


FLAG = Allowed("true or false", lambda v: isinstance(v, bool))
TEXT = Allowed("a string", lambda v: isinstance(v, str) and v != "")


def one_of(*choices: Any) -> Allowed:
    """Exactly one of ``choices`` (strings, typically)."""
    return Allowed("one of " + ", ".join(str(c) for c in choices), lambda v: not isinstance(v, (dict, list)) and v in choices)


def or_null(allowed: Allowed) -> Allowed:
    """``allowed``, or null (None)."""
    return Allowed(f"{allowed.words}, or null", lambda v: v is None or allowed.test(v))


def list_of(item: Allowed) -> Allowed:
    """A non-empty list whose every element is ``item``."""
    return Allowed(f"a non-empty list, each {item.words}",
                   lambda v: isinstance(v, (list, tuple)) and len(v) > 0 and all(item.test(e) for e in v))


@dataclass(frozen=True)
class ConfigSection:
    """A parameter section checked as a whole by its typed config: the keys are the dataclass ``cls``'s
    fields and ``build(values)`` raises CatalogError naming the key, the value and what is allowed."""

    cls: type
    build: Callable[[dict], Any]


@dataclass(frozen=True)
class ParameterSchema:
    """Every parameter's declaration: one :class:`Allowed` per dotted key, or whole sections checked by
    their config classes (so their validation is not written twice)."""

    keys: Mapping[str, Allowed] = field(default_factory=dict)
    sections: Mapping[str, ConfigSection] = field(default_factory=dict)

    def declares(self, dotted: str) -> bool:
        section, _, rest = dotted.partition(".")
        if section in self.sections:
            return rest.split(".")[0] in {f.name for f in fields(self.sections[section].cls)}
        return dotted in self.keys

    def problems(self, params: dict, subtrees: Iterable[str]) -> list[tuple[str, str]]:
        """``(dotted key, message)`` for every value under ``subtrees`` (a stage's declared parameters) of the
        resolved ``params`` that its declaration refuses. Undeclared keys pass (a test reports them)."""
        found: list[tuple[str, str]] = []
        for subtree in subtrees:
            value = params
            for part in subtree.split("."):
                value = value.get(part) if isinstance(value, dict) else None
            if subtree in self.sections:
                if not isinstance(value, dict):
                    found.append((subtree, _not_a_mapping(subtree, value)))
                    continue
                try:
                    self.sections[subtree].build(dict(value))
                except (CatalogError, TypeError, ValueError) as exc:
                    found.append((subtree, str(exc)))
                continue
            for dotted, leaf in parameter_leaves(value, f"{subtree}."):
                if dotted.partition(".")[0] in self.sections:
                    continue  # a leaf of a section its own stage checks whole
                if dotted in self.keys:
                    problem = self.keys[dotted].problem(dotted, leaf)
                elif any(key.startswith(dotted + ".") for key in self.keys):
                    problem = _not_a_mapping(dotted, leaf)
                else:
                    continue
                if problem:
                    found.append((dotted, problem))
        return found


def _not_a_mapping(dotted: str, value: Any) -> str:
    return f"{dotted} is {value!r}; allowed: a mapping of its parameters (see 'params:' in catalog.yaml)"
