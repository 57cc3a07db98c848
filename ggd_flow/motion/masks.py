"""The masks stage's settings and bookkeeping: which model (shipped or trained), where the shipped
weights are, and the attributes that describe a masks artifact.

Imports neither torch nor OpenCV at module level, so the stage can ask for the model's file while the engine
plans (the shipped weights are part of the masks stage's fingerprint). The prediction itself is
:func:`ggd_flow.motion.infer.predict_stored_sequence`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ggd_flow.config import config_from_dict
from ggd_flow.errors import CatalogError, InputDataError

if TYPE_CHECKING:
    from ggd_flow.motion.infer import InferenceOptions

SHIPPED_WEIGHTS = Path(__file__).resolve().parent / "weights"
"""Folder of the shipped motion models, ``gmm_<backbone>.pt``."""
MODEL_CHOICES = ("shipped", "trained")
QUEUE_PADDINGS = ("zeros", "first")
"""What fills the GMM's queue before the sequence start: zero feature maps (training, the paper) or
frame 0 (with frame 1's cue from frame 1 on; ``ggd_flow.motion.gmm.GMMStream``)."""


def check_dilation_radius(radius: object, key: str) -> None:
    """Raise CatalogError naming ``key`` unless ``radius`` is an integer >= 0 (a disk radius in pixels)."""
    if isinstance(radius, bool) or not isinstance(radius, int) or radius < 0:
        raise CatalogError(f"{key} is {radius!r}; it must be an integer >= 0")


@dataclass(frozen=True)
class MasksConfig:
    """The masks stage's settings (catalog block ``masks:``)."""

    model: str = "shipped"
    """shipped: ``ggd_flow/motion/weights/gmm_<backbone>.pt``; trained: the ``gmm_train`` stage's model."""
    dilation_radius: int = 1
    """Disk radius (pixels) the Otsu mask is dilated by: a margin around the mover for tracking and mapping.
    Chosen on validation (docs/gmm.md, "The dilation radius"): 1 scores higher J and F than 2 and tracks
    and maps the same."""
    queue_padding: str = "first"
    """What the GMM's queue holds before the sequence start: first (frame 0, with frame 1's cue from
    frame 1 on: the past looks like a scene that stood still) | zeros (as in training, the paper's).
    Measured on static scenes and the start of sequences (docs/gmm.md, "Static scenes and the start")."""
    refiner_reach: int | None = 7
    """Pixels: the pixel refiner's mask is kept within the GMM's own mask (Otsu and the nothing-moves
    rule on the GMM's probability) dilated by this much, so the refiner moves outlines but adds no
    regions and a frame the GMM finds static stays empty; null: unconstrained (before issue 18)."""
    refiner_regions: bool = True
    """With a reach: keep each connected region of the refined mask that reaches into the GMM's mask
    (dilated by the reach) whole, instead of only its pixels within the reach: large movers the patch
    grid covers only in part keep their whole outline (validation crowds: ATE 4.28 -> 3.70 cm), the
    refiner still adds no region of its own (docs/gmm.md, "Crowds from the first frame")."""

    def __post_init__(self) -> None:
        if self.model not in MODEL_CHOICES:
            raise CatalogError(f"masks.model is '{self.model}'; use one of {list(MODEL_CHOICES)}")
        check_dilation_radius(self.dilation_radius, "masks.dilation_radius")
        if self.queue_padding not in QUEUE_PADDINGS:
            raise CatalogError(f"masks.queue_padding is {self.queue_padding!r}; use one of {list(QUEUE_PADDINGS)}")
        if self.refiner_reach is not None:
            check_dilation_radius(self.refiner_reach, "masks.refiner_reach")
        if not isinstance(self.refiner_regions, bool):
            raise CatalogError(f"masks.refiner_regions is {self.refiner_regions!r}; use true or false")

    def inference_options(self) -> "InferenceOptions":
        """These settings as the inference path's options (imports torch: not while planning)."""
        from ggd_flow.motion.infer import InferenceOptions

        return InferenceOptions(queue_padding=self.queue_padding, refiner_reach=self.refiner_reach,
                                refiner_regions=self.refiner_regions)

    @classmethod
    def from_params(cls, params: dict) -> "MasksConfig":
        """Build from the catalog's ``masks:`` block; unknown keys are an error naming them."""
        return config_from_dict(cls, params, "params.masks")


def shipped_model_path(backbone: str) -> Path:
    """Where the shipped model for ``backbone`` features is (whether or not it exists)."""
    return SHIPPED_WEIGHTS / f"gmm_{backbone}.pt"


def existing_shipped_model(backbone: str) -> Path:
    """:func:`shipped_model_path`, or InputDataError naming the shipped models and what to do."""
    path = shipped_model_path(backbone)
    if not path.exists():
        shipped = sorted(p.stem.removeprefix("gmm_") for p in SHIPPED_WEIGHTS.glob("gmm_*.pt"))
        raise InputDataError(
            f"no shipped motion model for backbone '{backbone}' ({path} is absent; shipped: {shipped}); "
            "train one with masks.model=trained (runs gmm_train), or use features.backbone=alike-n"
        )
    return path


def mask_attributes(config: MasksConfig, model_file: Path, model_sha256: str, checkpoint: dict, model: Any,
                    refiner: Any | None) -> dict:
    """The attributes of a masks artifact made by ``model`` (a GMM) and ``refiner`` (or None) from
    ``checkpoint`` (read from ``model_file``, whose content hashes to ``model_sha256``)."""
    from ggd_flow.motion.postprocess import describe_rule  # OpenCV: not while planning

    return {
        "model": config.model,
        "model_file": Path(model_file).name,
        "model_sha256": model_sha256,
        "backbone": checkpoint.get("backbone"),
        "queue_length": model.config.queue_length,
        "motion_cue": model.config.cue_channels > 0,
        "mask_feedback": model.config.mask_feedback,
        "pixel_refiner": refiner is not None,
        "refiner_memory": refiner is not None and refiner.config.use_previous,
        "threshold_rule": describe_rule(),
        "dilation_radius": config.dilation_radius,
        "queue_padding": config.queue_padding,
        "refiner_reach": config.refiner_reach if refiner is not None else None,
        "refiner_regions": bool(config.refiner_regions and refiner is not None and config.refiner_reach is not None),
        "causal": True,
    }
