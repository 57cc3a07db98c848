"""The motion masks' evaluation protocol (docs/gmm.md, "Protocol"): which sequences train, which
decide (validation: early stopping, settings, post-processing) and which are only reported (test).

Names refer to the sequences of ``catalogs/davis.yaml`` and ``catalogs/masks_protocol.yaml``
(and the default catalog's toy_walker / toy_crowd). Every masks decision since issue 18 was made
on the validation lists; the test lists were scored once, after the decisions.

DAVIS has 14 sequences, too few for a fixed three-way split, so the learned model's DAVIS number is
leave-sequences-out cross-validation (:func:`davis_folds`): each sequence is scored by the one model
that neither trained nor early-stopped on it.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

DAVIS_2016 = ("blackswan", "bmx-trees", "breakdance", "camel", "car-shadow", "cows", "dog", "drift-straight",
              "horsejump-high", "libby", "motocross-jump", "paragliding-launch", "scooter-black", "soapbox")
"""The 14 DAVIS 2016 sequences of ``../shared/data/davis2016`` (catalog names ``davis_<name>``)."""

TOY_TRAIN = tuple(f"toy_train_{i}" for i in range(1, 9))
"""Synthetic training sequences of ``catalogs/davis.yaml`` (seeds 11-18)."""
TOY_VALIDATION = ("toy_val_1",)
"""Synthetic sequence every training run early-stops on besides its DAVIS validation pair (seed 21)."""

STATIC_VALIDATION = ("tum_desk", "toy_static_val_1", "toy_static_val_2")
"""Scenes where nothing moves that the masks' start-of-sequence and static settings were chosen on."""
STATIC_TEST = ("toy_static_test_1", "toy_static_test_2", "toy_static_test_3")
"""Scenes where nothing moves, reported only."""
MOVERS_VALIDATION = ("toy_walker", "toy_crowd", "davis_blackswan", "davis_dog", "davis_libby", "davis_soapbox")
"""Sequences with movers the masks settings were checked on (J must not drop); the DAVIS four are
the shipped model's own early-stopping split, so they are validation, never test, for it."""
MOVERS_TEST = ("toy_test_101", "toy_test_102", "toy_test_103")
"""Toy sequences with movers no masks setting, training or early stopping used, reported only."""

SPLITS = {"validation": (STATIC_VALIDATION, MOVERS_VALIDATION), "test": (STATIC_TEST, MOVERS_TEST)}
"""Split name -> (static sequences, sequences with movers)."""


class Fold(NamedTuple):
    """One cross-validation fold over DAVIS: catalog sequence names."""

    test: tuple[str, ...]
    """Scored by this fold's model only."""
    validation: tuple[str, ...]
    """Early stopping (with :data:`TOY_VALIDATION`)."""
    train: tuple[str, ...]
    """Trained on (with :data:`TOY_TRAIN`)."""


def davis_folds(sequences: Sequence[str] = DAVIS_2016, folds: int = 7) -> list[Fold]:
    """Leave-sequences-out folds over ``sequences`` (DAVIS names, alphabetical): fold k tests the
    k-th block of ``len / folds`` sequences, early-stops on the next block (cyclically) and trains
    on the rest, so every sequence is tested exactly once and never by a model that saw it."""
    names = [f"davis_{name}" for name in sorted(sequences)]
    if folds < 2 or len(names) % folds:
        raise ValueError(f"{len(names)} sequences do not split into {folds} equal folds (need >= 2 folds)")
    size = len(names) // folds
    blocks = [tuple(names[k * size:(k + 1) * size]) for k in range(folds)]
    return [Fold(blocks[k], blocks[(k + 1) % folds],
                 tuple(n for j, block in enumerate(blocks) if j not in (k, (k + 1) % folds) for n in block))
            for k in range(folds)]


def fold_composites(sources: dict[str, frozenset[str]], train: Sequence[str]) -> list[str]:
    """The composite training sequences a fold may use: those built only from its own training sequences.

    sources: composite name -> the catalog names of the sequences its background and pasted objects come
    from (``davis_<name>``); a composite with a validation or test sequence's background or object would
    show the fold what it is scored on. Order kept.
    """
    allowed = set(train)
    return [name for name, used in sources.items() if used and used <= allowed]
