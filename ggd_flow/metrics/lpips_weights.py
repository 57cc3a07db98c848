"""Where LPIPS's weight files are looked for (no torch import: ``ggd-flow status`` fingerprints them).

Two files per network, neither downloadable here nor shipped (docs/mapping.md, "LPIPS"):

* the backbone, torchvision's ImageNet classifier: ``evaluate.lpips_backbone``, else the file torchvision itself
  caches, ``<torch hub dir>/checkpoints/<file>`` (``$TORCH_HOME/hub``, default ``~/.cache/torch/hub``, exactly
  ``torch.hub.get_dir()``), so a machine where torchvision once downloaded it needs nothing set;
* the heads, the ``lpips`` package's ``weights/v0.1/<net>.pth``: ``evaluate.lpips_heads``, else that file in an
  installed ``lpips`` package (found without importing it).

A path the user set must exist (an error); a default that is absent only makes LPIPS unavailable, and
:func:`missing_reason` says which file to get and from where.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

from ggd_flow.config import torch_hub_dir
from ggd_flow.errors import CatalogError

BACKBONE_FILES = {"alex": "alexnet-owt-7be5be79.pth", "vgg": "vgg16-397923af.pth"}
BACKBONE_URL = "https://download.pytorch.org/models"
HEADS_URL = "https://github.com/richzhang/PerceptualSimilarity/tree/master/lpips/weights/v0.1"
NETS = ("none", *BACKBONE_FILES)


@dataclass(frozen=True)
class LpipsFiles:
    """The two files of one LPIPS network, found or not."""

    net: str
    backbone: Path
    heads: Path | None
    """None: no path set and no ``lpips`` package installed."""

    def available(self) -> bool:
        return self.backbone.is_file() and self.heads is not None and self.heads.is_file()

    def missing_reason(self) -> str:
        """One line for the metrics' note: what is missing and how to get it ('' when both are there)."""
        parts = []
        if not self.backbone.is_file():
            parts.append(f"no {self.net} backbone at {self.backbone} (get {BACKBONE_URL}/{BACKBONE_FILES[self.net]} "
                         "or set evaluate.lpips_backbone)")
        if self.heads is None or not self.heads.is_file():
            parts.append(f"no LPIPS heads {self.net}.pth (pip install lpips, or get it from {HEADS_URL} and set evaluate.lpips_heads)")
        return f"LPIPS unavailable: {'; '.join(parts)}" if parts else ""

    def existing(self) -> list[Path]:
        """The files that exist, for the fingerprint: LPIPS reruns when they appear or change."""
        return [path for path in (self.backbone, self.heads) if path is not None and path.is_file()]


def lpips_files(net: str, backbone: str | None, heads: str | None) -> LpipsFiles | None:
    """The files for ``evaluate.lpips`` = ``net`` (None for ``none``); a path set but absent is a CatalogError."""
    if net not in NETS:
        raise CatalogError(f"evaluate.lpips is {net!r}; use one of {', '.join(NETS)}")
    if net == "none":
        return None
    for key, value in (("evaluate.lpips_backbone", backbone), ("evaluate.lpips_heads", heads)):
        if value is not None and not Path(value).expanduser().is_file():
            raise CatalogError(f"{key} is {value}, which is not a file; point it at the LPIPS-{net} weights or set it to null")
    backbone_path = Path(backbone).expanduser() if backbone else torch_hub_dir() / "checkpoints" / BACKBONE_FILES[net]
    if heads:
        heads_path: Path | None = Path(heads).expanduser()
    else:
        spec = importlib.util.find_spec("lpips")
        heads_path = Path(spec.origin).parent / "weights" / "v0.1" / f"{net}.pth" if spec and spec.origin else None
    return LpipsFiles(net, backbone_path, heads_path)
