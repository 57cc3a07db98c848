"""What the report is made from: plain containers the report stage fills from the catalog, so the
report itself (``ggd_flow.report.build``) needs no file or catalog access and tests can build one
from arrays. ``None`` everywhere means "its stage has not run" (or the source has no such data).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd


def strip_indices(count: int, columns: int) -> np.ndarray:  # -> [min(count, columns)] int64
    """Frame indices evenly spread over a sequence of ``count`` frames, first and last included."""
    if count <= 0 or columns <= 0:
        return np.zeros(0, np.int64)
    return np.unique(np.linspace(0, count - 1, min(count, columns)).round().astype(np.int64))


@dataclass
class FrameStrip:
    """A few frames of a sequence and what the pipeline made of them, all ``[K, ...]`` on ``indices``."""

    indices: np.ndarray  # [K] int64 frame indices
    frames: np.ndarray  # [K, H, W, 3] uint8
    masks: np.ndarray | None = None  # [K, H, W] bool, predicted dynamic pixels
    probabilities: np.ndarray | None = None  # [K, H, W] float32, predicted probability of motion
    true_masks: np.ndarray | None = None  # [K, H, W] bool, ground truth
    renders: np.ndarray | None = None  # [K, H, W, 3] uint8, the map rendered from the tracked pose
    depths: np.ndarray | None = None  # [K, H, W] float32, rendered depth
    uncertainty: np.ndarray | None = None  # [K, H, W] float32

    def __post_init__(self) -> None:
        count = len(self.indices)
        assert self.frames.ndim == 4 and self.frames.shape[0] == count, f"frames are [K, H, W, 3], got {self.frames.shape}"
        size = self.frames.shape[:3]
        for name in ("masks", "probabilities", "true_masks", "depths", "uncertainty"):
            value = getattr(self, name)
            assert value is None or value.shape == size, f"{name} must be {size}, got {value.shape}"
        assert self.renders is None or self.renders.shape == self.frames.shape, f"renders must be {self.frames.shape}"


@dataclass
class SequenceArtifacts:
    """One sequence's results."""

    name: str
    frame_count: int
    size: tuple[int, int]
    """(H, W) of the stored frames."""
    source: str = ""
    strip: FrameStrip | None = None
    estimate: tuple[np.ndarray, np.ndarray] | None = None
    """(timestamps [N] float64, camera-to-world poses [N, 4, 4]) of the tracked trajectory."""
    reference: tuple[np.ndarray, np.ndarray] | None = None
    """The same for the ground truth."""
    evaluation: dict | None = None
    """The row of ``07_eval/{seq}.parquet`` (columns of stages/evaluate.py and the mapping ones)."""
    mask_scores: pd.DataFrame | None = None
    """Per-frame J and F (``07_eval/masks/{seq}.parquet``); empty without ground-truth masks."""
    map_points: np.ndarray | None = None  # [G, 3] Gaussian centres, subsampled
    map_colours: np.ndarray | None = None  # [G, 3] float RGB in [0, 1]
    map_total: int = 0
    """Gaussians in the whole map (``map_points`` is a subset)."""
    manifests: dict = field(default_factory=dict)
    """Stage name -> the manifest of its step for this sequence."""


@dataclass
class RunArtifacts:
    """Everything in one data directory the report shows."""

    sequences: list[SequenceArtifacts]
    stages: list[str]
    """Every stage of the pipeline, in order (those without manifests are reported as not run)."""
    global_manifests: dict = field(default_factory=dict)
    """Stage name -> manifest of a global step (``gmm_train``)."""
    ablations: dict = field(default_factory=dict)
    """Title -> long table (``variant``, ``seq`` and metric columns), see docs/report.md."""
    data_dir: str = ""
    align: str = "sim3"
    max_time_difference: float = 0.01
    created: str = ""
    """When the report was made (shown, not computed from)."""
