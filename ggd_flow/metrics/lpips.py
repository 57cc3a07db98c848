"""LPIPS (Zhang et al., CVPR 2018, version 0.1): a learned perceptual distance between a render and its frame.

The network is the ``lpips`` package's, rebuilt here so that it needs neither that package nor torchvision at
run time, only their weight files (which cannot be downloaded here, so the user brings them;
:mod:`ggd_flow.metrics.lpips_weights` says where they are looked for):

* the backbone: torchvision's ImageNet classifier, its ``features`` part (``alexnet-owt-7be5be79.pth`` or
  ``vgg16-397923af.pth``; keys ``features.<index>.weight`` in torchvision's module order, the classifier's keys
  are ignored);
* the heads: one bias-free 1x1 convolution per tapped layer, ``lin<k>.model.1.weight`` ``[1, C_k, 1, 1]``
  (the ``lpips`` package's ``weights/v0.1/<net>.pth``).

Distance, images in [0, 1]: ``x -> (2x - 1 - shift) / scale`` (the package's scaling layer), the backbone's
ReLU outputs at five depths, each unit-normalised over channels, squared difference, the head's weighted
channel sum, and the sum over layers of its spatial mean. With a static mask the per-layer maps are first
upsampled bilinearly to the image (the package's ``spatial=True``) and averaged over the static pixels
only, after the render's dynamic pixels were replaced by the frame's so that the mover, present in the
frame and absent from the render, does not raise the distance of the static pixels around it through the
receptive fields.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ggd_flow.errors import InputDataError


@dataclass(frozen=True)
class BackboneSpec:
    """A torchvision ``features`` stack, as LPIPS taps it."""

    layers: tuple[tuple, ...]
    """torchvision's modules in order: ``("conv", in, out, kernel, stride, padding)``, ``("relu",)`` or
    ``("pool", kernel, stride)``; the index in this tuple is the index in the state dict's keys."""
    taps: tuple[int, ...]
    """Indices of the ReLUs whose outputs are compared (the package's slice ends)."""


def _vgg16_layers() -> tuple[tuple, ...]:
    layers: list[tuple] = []
    channels = 3
    for width, convs in ((64, 2), (128, 2), (256, 3), (512, 3), (512, 3)):
        for _ in range(convs):
            layers += [("conv", channels, width, 3, 1, 1), ("relu",)]
            channels = width
        layers.append(("pool", 2, 2))
    return tuple(layers)


BACKBONES: dict[str, BackboneSpec] = {
    "alex": BackboneSpec(
        layers=(("conv", 3, 64, 11, 4, 2), ("relu",), ("pool", 3, 2), ("conv", 64, 192, 5, 1, 2), ("relu",), ("pool", 3, 2),
                ("conv", 192, 384, 3, 1, 1), ("relu",), ("conv", 384, 256, 3, 1, 1), ("relu",), ("conv", 256, 256, 3, 1, 1),
                ("relu",)),
        taps=(1, 4, 7, 9, 11),
    ),
    "vgg": BackboneSpec(layers=_vgg16_layers()[:30], taps=(3, 8, 15, 22, 29)),  # the last pool is never tapped
}
SHIFT = (-0.030, -0.088, -0.188)  # the package's ScalingLayer: ImageNet statistics in [-1, 1] units
SCALE = (0.458, 0.448, 0.450)


def _module(layer: tuple) -> nn.Module:
    kind = layer[0]
    if kind == "conv":
        _, cin, cout, kernel, stride, padding = layer
        return nn.Conv2d(cin, cout, kernel, stride, padding)
    if kind == "relu":
        return nn.ReLU()
    return nn.MaxPool2d(layer[1], layer[2])


class Lpips(nn.Module):
    """LPIPS v0.1 with a frozen backbone and heads; build it with :func:`build_lpips`."""

    def __init__(self, net: str):
        super().__init__()
        if net not in BACKBONES:
            raise ValueError(f"LPIPS network {net!r} is not one of {', '.join(BACKBONES)}")
        self.net = net
        spec = BACKBONES[net]
        self.features = nn.Sequential(*(_module(layer) for layer in spec.layers))
        self.taps = spec.taps
        widths = [next(layer[2] for layer in reversed(spec.layers[: tap + 1]) if layer[0] == "conv") for tap in spec.taps]
        self.heads = nn.ModuleList(nn.Conv2d(width, 1, 1, bias=False) for width in widths)
        self.register_buffer("shift", torch.tensor(SHIFT).view(1, 3, 1, 1))
        self.register_buffer("scale", torch.tensor(SCALE).view(1, 3, 1, 1))

    def layer_distances(
        self,
        x: torch.Tensor,  # [B, 3, H, W] in [0, 1]
        y: torch.Tensor,  # [B, 3, H, W] in [0, 1]
    ) -> list[torch.Tensor]:  # per tapped layer [B, 1, h_k, w_k]
        """The head-weighted squared differences of the unit-normalised activations, one map per layer."""
        assert x.shape == y.shape and x.ndim == 4 and x.shape[1] == 3, f"x and y are [B, 3, H, W], got {tuple(x.shape)} and {tuple(y.shape)}"
        both = (torch.cat([x, y]) * 2 - 1 - self.shift) / self.scale
        maps = []
        for index, module in enumerate(self.features):
            both = module(both)
            if index in self.taps:
                unit = both / (both.square().sum(dim=1, keepdim=True).sqrt() + 1e-10)
                first, second = unit.chunk(2)
                maps.append(self.heads[len(maps)]((first - second).square()))
        return maps

    def forward(
        self,
        x: torch.Tensor,  # [B, 3, H, W] in [0, 1]
        y: torch.Tensor,  # [B, 3, H, W] in [0, 1]
        static: torch.Tensor | None = None,  # [B, 1, H, W] bool: the pixels that count; None: all
    ) -> torch.Tensor:  # [B]
        """LPIPS per image: over the whole image (the package's default) or over its static pixels (module doc).

        An image with no static pixel gives NaN."""
        if static is None:
            return sum(distance.mean(dim=(1, 2, 3)) for distance in self.layer_distances(x, y))
        assert static.shape == (x.shape[0], 1, *x.shape[2:]) and static.dtype == torch.bool, (
            f"static is [B, 1, H, W] bool for images {tuple(x.shape)}, got {static.dtype} {tuple(static.shape)}"
        )
        x = torch.where(static, x, y)
        spatial = self.distance_map(x, y)
        weight = static.to(spatial.dtype)
        return (spatial * weight).sum(dim=(1, 2, 3)) / weight.sum(dim=(1, 2, 3))

    def distance_map(
        self,
        x: torch.Tensor,  # [B, 3, H, W] in [0, 1]
        y: torch.Tensor,  # [B, 3, H, W] in [0, 1]
    ) -> torch.Tensor:  # [B, 1, H, W]
        """The package's ``spatial=True`` output: every layer's map upsampled to the image and summed."""
        size = x.shape[2:]
        return sum(F.interpolate(distance, size=size, mode="bilinear", align_corners=False) for distance in self.layer_distances(x, y))


def build_lpips(net: str, backbone_state: dict, heads_state: dict, where: str = "the given weights") -> Lpips:
    """LPIPS ``net`` (alex | vgg) from torchvision's classifier state dict and the package's heads, strictly:
    a missing, unexpected or mis-shaped key raises InputDataError naming every one and ``where``."""
    model = Lpips(net)
    wanted = {f"features.{name}": tensor for name, tensor in model.features.state_dict().items()}
    wanted.update({f"lin{k}.model.1.weight": head.weight for k, head in enumerate(model.heads)})
    given = {key: value for key, value in backbone_state.items() if key.startswith("features.")}
    given.update({key: value for key, value in heads_state.items() if key.startswith("lin")})
    problems = [f"missing {key}" for key in wanted if key not in given]
    problems += [f"unexpected {key}" for key in given if key not in wanted]
    problems += [f"{key} is {tuple(given[key].shape)}, expected {tuple(tensor.shape)}"
                 for key, tensor in wanted.items() if key in given and tuple(given[key].shape) != tuple(tensor.shape)]
    if problems:
        raise InputDataError(f"{where} are not LPIPS-{net} weights (torchvision's {net} classifier and lpips' v0.1 heads): "
                             + "; ".join(problems))
    model.features.load_state_dict({key.removeprefix("features."): given[key] for key in wanted if key.startswith("features.")})
    for k, head in enumerate(model.heads):
        head.weight.data.copy_(given[f"lin{k}.model.1.weight"])
    return model.eval().requires_grad_(False)
