"""Configuration of a synthetic dynamic scene (the ``toy`` source)."""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from typing import Any

from ggd_flow.config import reject_unknown_keys
from ggd_flow.errors import CatalogError

CATALOG_ENTRY_KEYS = frozenset({"source", "path", "params"})
"""Keys of a catalog sequence entry that belong to the catalog, not to the generator:
``from_options`` skips them so a reader can pass the whole entry."""

MAX_MOVERS = 7
"""Mover 0 plus two crossers on each of three lanes (see ``scene.py``); more would walk through each other."""


@dataclass(frozen=True)
class ToyConfig:
    """Everything that determines a toy sequence: the same config gives byte-identical frames."""

    seed: int = 0
    """Random seed of the scene layout, textures, trajectories and mover paths."""
    frames: int = 120
    """Number of frames (the sequence lasts ``frames / fps`` seconds)."""
    size: tuple[int, int] = (240, 320)
    """Image size ``(H, W)`` in pixels."""
    movers: int = 2
    """Independently moving objects. Mover 0 walks, stands still for the ``pause`` stretch, then
    walks again (the transiently static case); the others cross the room, entering and leaving the view."""
    speed: float = 1.0
    """Camera speed scale: 1.0 is a slow handheld sweep (about 0.18 m/s and 6 deg/s on average, peaks 0.3 m/s and 12 deg/s)."""
    fps: float = 30.0
    """Frame rate in Hz; timestamps step by ``1 / fps``."""
    hfov_deg: float = 62.0
    """Horizontal field of view in degrees (square pixels; TUM's Kinect has about 62 deg)."""
    mover_speed: float = 1.0
    """Walking speed scale of the movers: 1.0 is 0.7 m/s for mover 0 and 1.2-1.6 m/s for the others."""
    pause: tuple[float, float] = (0.3, 0.65)
    """Start and end of mover 0's standstill, as fractions of the sequence duration."""
    shake: float = 1.0
    """Scale of the handheld jitter (a few millimetres and a few tenths of a degree at 1.0); 0 is a smooth path."""
    articulated: bool = False
    """People walk with swinging legs and arms (head, torso, two legs, two arms: a non-rigid mover whose parts move
    relative to each other); False draws every mover as one rigid box. Carts and robots stay rigid either way."""

    def __post_init__(self) -> None:
        _check(isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0,
               "seed", self.seed, "a non-negative integer")
        _check(isinstance(self.frames, int) and not isinstance(self.frames, bool) and 2 <= self.frames <= 100_000,
               "frames", self.frames, "an integer between 2 and 100000")
        _check(isinstance(self.size, tuple) and len(self.size) == 2
               and all(isinstance(s, int) and not isinstance(s, bool) and 16 <= s <= 4096 for s in self.size),
               "size", self.size, "(H, W) with integers between 16 and 4096, e.g. [240, 320] or '240x320'")
        _check(isinstance(self.movers, int) and not isinstance(self.movers, bool) and 0 <= self.movers <= MAX_MOVERS,
               "movers", self.movers, f"an integer between 0 and {MAX_MOVERS}")
        _check(_is_number(self.speed) and 0.0 <= self.speed <= 10.0, "speed", self.speed, "a number between 0 and 10")
        _check(_is_number(self.fps) and 1.0 <= self.fps <= 1000.0, "fps", self.fps, "a number between 1 and 1000")
        _check(_is_number(self.hfov_deg) and 20.0 <= self.hfov_deg <= 120.0,
               "hfov_deg", self.hfov_deg, "a number of degrees between 20 and 120")
        _check(_is_number(self.mover_speed) and 0.0 < self.mover_speed <= 5.0,
               "mover_speed", self.mover_speed, "a number above 0 and at most 5")
        _check(isinstance(self.pause, tuple) and len(self.pause) == 2 and all(_is_number(p) for p in self.pause)
               and 0.0 <= self.pause[0] < self.pause[1] <= 1.0,
               "pause", self.pause, "[start, end] fractions of the sequence with 0 <= start < end <= 1")
        _check(_is_number(self.shake) and 0.0 <= self.shake <= 10.0, "shake", self.shake, "a number between 0 and 10")
        _check(isinstance(self.articulated, bool), "articulated", self.articulated, "true or false")

    @classmethod
    def from_options(cls, options: dict[str, Any], where: str = "toy sequence options") -> ToyConfig:
        """Config from catalog sequence keys (``seed``, ``frames``, ``size`` as ``[H, W]`` or ``"HxW"``, ...).

        Unset keys keep their defaults; the catalog's own keys (``source``, ``path``, ``params``)
        are skipped. ``where`` names the options' origin in error messages, e.g.
        ``"catalog sequence 'toy_walker'"``. Raises ``CatalogError`` naming an unknown key or bad value.
        """
        if not isinstance(options, dict):
            raise CatalogError(f"{where}: expected a mapping of toy options, got {type(options).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        reject_unknown_keys(cls, options, f"{where} (toy options)", ignore=CATALOG_ENTRY_KEYS)
        try:
            return cls(**{key: _coerce(key, value) for key, value in options.items() if key in known})
        except CatalogError as error:
            raise CatalogError(f"{where}: {error}") from None

    @property
    def duration(self) -> float:
        """Sequence duration in seconds."""
        return self.frames / self.fps


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _check(ok: bool, key: str, value: Any, expected: str) -> None:
    if not ok:
        raise CatalogError(f"toy option '{key}' = {value!r} is invalid: expected {expected}")


def _coerce(key: str, value: Any) -> Any:
    """YAML/JSON values to the field types: lists to tuples, 'HxW' to a size, integers to floats where
    the field is a float (so ``speed: 1`` and ``speed: 1.0`` give the same config and stamp)."""
    if key == "size" and isinstance(value, str):
        match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", value)
        if match is None:
            _check(False, key, value, "'HxW' such as '240x320', or [H, W]")
        return (int(match.group(1)), int(match.group(2)))
    if isinstance(value, list):
        return tuple(float(v) if key == "pause" and _is_number(v) else v for v in value)
    if key in _FLOAT_FIELDS and _is_number(value):
        return float(value)
    return value


_FLOAT_FIELDS = frozenset(f.name for f in dataclasses.fields(ToyConfig) if f.type == "float")
