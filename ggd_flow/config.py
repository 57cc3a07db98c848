"""Building typed dataclass configs from plain dicts (catalog blocks, checkpoint records)."""

from __future__ import annotations

from dataclasses import fields
from typing import Any, TypeVar

from ggd_flow.errors import CatalogError

ConfigT = TypeVar("ConfigT")


def reject_unknown_keys(cls: type, values: dict[str, Any], where: str, error: type[Exception] = CatalogError,
                        ignore: frozenset[str] = frozenset()) -> None:
    """Raise ``error`` naming every key of ``values`` that is not a field of the dataclass ``cls`` (nor in ``ignore``),
    ``where`` it was found and the known keys."""
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known - ignore)
    if unknown:
        raise error(f"unknown key(s) {unknown} in {where}; known keys: {sorted(known)}")


def config_from_dict(cls: type[ConfigT], values: dict[str, Any], where: str, error: type[Exception] = CatalogError) -> ConfigT:
    """``cls(**values)``, but an unknown key raises ``error`` naming it, ``where`` it was found and the known keys."""
    reject_unknown_keys(cls, values, where, error)
    return cls(**values)


def require_numbers(config: Any, where: str) -> None:
    """Raise CatalogError unless every field of the dataclass ``config`` is an int or float (not a bool)."""
    for f in fields(config):
        value = getattr(config, f.name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise CatalogError(f"{where}.{f.name} is {value!r}; it must be a number (default {f.default})")
