"""ToyConfig: defaults, catalog options, and errors that name the bad key."""

from __future__ import annotations

import pytest

from ggd_flow.errors import CatalogError
from ggd_flow.toy import ToyConfig


def test_defaults_are_the_documented_ones():
    config = ToyConfig()
    assert (config.seed, config.frames, config.size, config.movers, config.fps) == (0, 120, (240, 320), 2, 30.0)
    assert config.duration == pytest.approx(4.0)
    assert config.articulated is False


@pytest.mark.parametrize("size", [[96, 128], "96x128", " 96 X 128 ", (96, 128)])
def test_from_options_accepts_catalog_forms_of_size(size):
    config = ToyConfig.from_options({"source": "toy", "seed": 3, "frames": 10, "size": size, "movers": 4, "speed": 0.5})
    assert config == ToyConfig(seed=3, frames=10, size=(96, 128), movers=4, speed=0.5)


def test_from_options_turns_lists_into_tuples_so_configs_compare_and_hash():
    config = ToyConfig.from_options({"pause": [0.2, 0.5], "path": None, "params": {}})
    assert config.pause == (0.2, 0.5)
    assert hash(config) == hash(ToyConfig(pause=(0.2, 0.5)))


def test_unknown_option_is_named_with_its_origin():
    with pytest.raises(CatalogError, match=r"unknown key\(s\) \['mover'\] in catalog sequence 'toy_x' \(toy options\).*movers"):
        ToyConfig.from_options({"mover": 2}, where="catalog sequence 'toy_x'")


@pytest.mark.parametrize("key, value", [
    ("size", "240by320"), ("size", [240]), ("size", [0, 320]), ("size", [240.5, 320]),
    ("frames", 0), ("frames", "120"), ("frames", True), ("seed", -1), ("seed", 1.5),
    ("movers", 99), ("movers", -1), ("speed", -0.1), ("speed", float("nan")), ("fps", 0),
    ("hfov_deg", 170), ("mover_speed", 0), ("pause", [0.7, 0.3]), ("pause", [0.1]), ("shake", -1),
    ("articulated", "yes"), ("articulated", 1),
])
def test_bad_values_raise_catalog_error_naming_the_key(key, value):
    with pytest.raises(CatalogError, match=rf"toy sequence options: toy option '{key}' = .* is invalid: expected"):
        ToyConfig.from_options({key: value})


def test_non_mapping_options_are_rejected():
    with pytest.raises(CatalogError, match="expected a mapping"):
        ToyConfig.from_options(["seed", 1])  # type: ignore[arg-type]


def test_direct_construction_is_validated_too():
    with pytest.raises(CatalogError, match="'frames'"):
        ToyConfig(frames=1)


def test_integer_values_of_float_options_give_the_same_config():
    config = ToyConfig.from_options({"speed": 1, "fps": 30, "pause": [0, 1]})
    assert config == ToyConfig(pause=(0.0, 1.0))
    assert isinstance(config.speed, float) and isinstance(config.fps, float) and isinstance(config.pause[0], float)
