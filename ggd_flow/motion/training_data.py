"""The data motion-model training reads: one sequence's arrays in memory, the split, and the
checks that every sequence of it fits the others (frames, grid, backbone, patch size).

Arrays come in already opened (lazy zarr arrays or numpy): this module reads them, it opens no
files. ``stages/gmm_train.py`` and ``benchmarks/gmm_quality.py`` both load their sequences here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, Mapping, Sequence

import numpy as np

from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.io.spec import pasted_sequences

TRAINING_FLOW_KEYS = ("preset", "dis_finest_scale", "dis_patch_size", "dis_patch_stride", "ego_motion")
"""Flow-artifact attributes a checkpoint records (None: the preset's value, or an artifact older than the key)."""


@dataclass
class TrainingSequence:
    """One sequence to train or validate on; arrays may be lazy (zarr) and are read per clip."""

    name: str
    features: object  # [N, H', W', C] float16/float32 (numpy or zarr array)
    masks: object  # [N, H, W] bool ground truth
    cue: object | None = None  # [N, H', W', K] float32, or None for a features-only model
    synthetic: bool = False
    """True for toy sequences (drawn with probability ``toy_fraction``)."""
    pasted: bool = False
    """True for copy-paste composites of real sequences (a DAVIS entry with ``paste:``; ``paste_fraction``)."""
    frames: object | None = None  # [N, H, W, 3] uint8 RGB; needed only to train the pixel refiner
    residual: object | None = None  # [N, H, W, 2] ego-motion residual in pixels (03_flow); refiner only
    flow: object | None = None  # [N, H, W, 2] flow t-1 -> t in pixels (03_flow); refiner memory only

    def __post_init__(self) -> None:
        n = self.features.shape[0]
        if self.masks.shape[0] != n or (self.cue is not None and self.cue.shape[:3] != self.features.shape[:3]):
            raise ValueError(
                f"sequence '{self.name}': features {tuple(self.features.shape)}, masks {tuple(self.masks.shape)} and "
                f"cue {None if self.cue is None else tuple(self.cue.shape)} disagree on frames or grid"
            )
        for name, array, channels in (("frames", self.frames, 3), ("residual", self.residual, 2), ("flow", self.flow, 2)):
            if array is not None and tuple(array.shape) != (*self.masks.shape, channels):
                raise ValueError(
                    f"sequence '{self.name}': {name} {tuple(array.shape)} do not match masks {tuple(self.masks.shape)}"
                )

    def __len__(self) -> int:
        return int(self.features.shape[0])

    def per_frame(self, name: str) -> Iterator | None:
        """The array field ``name`` frame by frame (read lazily, in order), or None if it is absent."""
        array = getattr(self, name)
        return None if array is None else (array[i] for i in range(len(self)))


def is_synthetic(entry: Mapping) -> bool:
    """Whether a catalog sequence entry is a synthetic toy sequence (drawn with ``toy_fraction``)."""
    return entry.get("source") == "toy"


def is_pasted(entry: Mapping) -> bool:
    """Whether a catalog sequence entry is a copy-paste composite of real sequences (``paste_fraction``)."""
    return bool(pasted_sequences(dict(entry)))


def training_datasets(refine: bool) -> tuple[str, ...]:
    """Datasets read per sequence: features, flow (cue; residual and flow for the refiner),
    ground-truth masks, and the RGB frames when the refiner trains."""
    return ("features", "flow", "gt_masks") + (("frames",) if refine else ())


def check_split(train: Sequence[str], val: Sequence[str], known: Sequence[str]) -> tuple[list[str], list[str]]:
    """``(train, val)`` as lists, checked: every name in ``known`` (the catalog's sequences), both
    non-empty and disjoint; else CatalogError naming the problem."""
    train, val = list(train), list(val)
    known = set(known)
    unknown = [s for s in train + val if s not in known]
    if unknown:
        raise CatalogError(
            f"gmm.train_sequences / gmm.val_sequences name {unknown}, which are not in the catalog's sequences "
            f"({sorted(known)}); add them (e.g. --catalog catalogs/davis.yaml) or fix the lists"
        )
    overlap = sorted(set(train) & set(val))
    if overlap or not train or not val:
        raise CatalogError(
            f"gmm split: training {train} and validation {val} must both be non-empty and disjoint (shared: {overlap})"
        )
    return train, val


DAVIS_SOURCES = (
    "DAVIS 2016 from https://davischallenge.org/davis2016/code.html (DAVIS-data.zip, 480p) or DAVIS 2017 "
    "from https://davischallenge.org/davis2017/code.html (TrainVal, 480p; the same sequences and more)"
)
"""Where a user gets the DAVIS data the training split names (docs/gmm.md, "Your own DAVIS")."""


def missing_davis_message(missing: Mapping[str, str], catalog_file: str) -> str | None:
    """One message for the training split's DAVIS sequences whose data is absent, or None.

    ``missing``: sequence name -> the folder that should hold its frames (``JPEGImages/480p/<seq>``),
    for those where it does not exist; ``catalog_file`` declares them.
    """
    if not missing:
        return None
    (first, folder), *rest = missing.items()
    others = f" and {len(rest)} more ({', '.join(name for name, _ in rest)})" if rest else ""
    return (
        f"gmm_train trains on DAVIS, but the frames of '{first}' ({folder}){others} are not there. Get "
        f"{DAVIS_SOURCES}, unpack it and set its root (the folder holding JPEGImages/ and Annotations/) once, "
        f"on the '&davis_root' line of {catalog_file}; or train without DAVIS: drop the davis_* names from "
        "gmm.train_sequences / gmm.val_sequences"
    )


def check_feature_attributes(attributes: Mapping[str, Mapping], backbone: str) -> tuple[str, int]:
    """``attributes``: sequence -> attrs of its features artifact, in split order. Every sequence
    must share the first one's backbone and patch size, and the backbone must be ``backbone``
    (``features.backbone``); else InputDataError naming the sequences. Returns (backbone, patch size)."""
    (first, first_attrs), *_ = attributes.items()
    found = (first_attrs.get("backbone"), first_attrs.get("patch_size"))
    for seq, attrs in attributes.items():
        if (attrs.get("backbone"), attrs.get("patch_size")) != found:
            raise InputDataError(
                f"features of '{seq}' are {attrs.get('backbone')}/{attrs.get('patch_size')} px but those of "
                f"'{first}' are {found[0]}/{found[1]} px; re-run the features stage for all of them"
            )
    if found[0] != backbone:
        raise InputDataError(
            f"features of '{first}' were made with '{found[0]}', the catalog asks for '{backbone}'; re-run the features stage"
        )
    return found[0], int(found[1])


def load_training_sequence(
    name: str,
    features,  # [N, H', W', C] float16 (03_features)
    masks,  # [N, H, W] bool (gt_masks)
    flow: Mapping,  # the 03_flow group: "cue" [N, H', W', 2], "residual" and "flow" [N, H, W, 2]
    frames=None,  # [N, H, W, 3] uint8 RGB, or None when no refiner trains
    *,
    synthetic: bool,
    use_cue: bool,
    dense_flow: bool = False,
    pasted: bool = False,
) -> TrainingSequence:
    """One sequence's arrays read into memory, after checking they agree on frames, size and grid.

    Features stay float16 as stored (a few MB per sequence); with ``frames`` also the RGB frames
    and the dense residual the refiner trains on (~30 MB more), and with ``dense_flow`` the flow a
    refiner with the memory input needs (~30 MB more).
    """
    pixels = frames is not None
    if (features.shape[0] != masks.shape[0] or flow["cue"].shape[:3] != features.shape[:3]
            or (pixels and (frames.shape[:3] != masks.shape or flow["residual"].shape[:3] != masks.shape))
            or (dense_flow and flow["flow"].shape[:3] != masks.shape)):
        raise InputDataError(
            f"sequence '{name}': features {features.shape}, gt_masks {masks.shape}, flow cue {flow['cue'].shape}"
            + (f", frames {frames.shape}, flow residual {flow['residual'].shape} and flow {flow['flow'].shape}" if pixels else "")
            + " disagree on frames, size or patch grid; re-run ingest, features and flow for it"
        )
    return TrainingSequence(
        name=name,
        features=np.asarray(features[:]),
        masks=np.asarray(masks[:], bool),
        cue=np.asarray(flow["cue"][:], np.float32) if use_cue else None,
        synthetic=synthetic,
        pasted=pasted,
        frames=np.asarray(frames[:]) if pixels else None,
        residual=np.asarray(flow["residual"][:]) if pixels else None,
        flow=np.asarray(flow["flow"][:]) if dense_flow else None,
    )
