"""Regenerates ``tests/data/lpips_reference.pt``: the ``lpips`` package's own outputs, to test ggd_flow.metrics.lpips.

Not part of the product and not run by the tests: it needs ``lpips`` (0.1.4, BSD-2) and torchvision, which
ggd-flow does not depend on. On this project's CPU-only machine torchvision's PyPI wheel is a CUDA build
whose compiled operators cannot load; its models still work once its operator registration is skipped,
which is what the first lines of ``main`` do. Run as::

    pip install --no-deps --target /tmp/lpips_ref lpips==0.1.4 torchvision==0.28.0 tqdm
    PYTHONPATH=/tmp/lpips_ref .venv/bin/python tests/data/make_lpips_reference.py

Weights are random, drawn by :func:`rule_tensor` from the key list that torchvision and lpips produce (so
the test regenerates them from the fixture's ``keys`` alone), for both networks LPIPS offers here.
"""

from __future__ import annotations

import sys
import types
from pathlib import Path

import torch

SEED_BASE = 2000
OUT = Path(__file__).with_name("lpips_reference.pt")


def rule_tensor(index: int, key: str, shape: list[int]) -> torch.Tensor:
    """The i-th key's random tensor: He-scaled convolutions, small biases, positive heads (as trained ones are)."""
    generator = torch.Generator().manual_seed(SEED_BASE + index)
    if key.startswith("lin"):
        return 0.1 * torch.rand(shape, generator=generator)
    if key.endswith("bias"):
        return 0.01 * torch.randn(shape, generator=generator)
    fan_in = torch.Size(shape).numel() // shape[0]
    return torch.randn(shape, generator=generator) * (2.0 / fan_in) ** 0.5


def rule_weights(keys: list) -> tuple[dict, dict]:
    """(torchvision-style backbone state, lpips-style heads state) drawn by the rule from a fixture's ``keys``."""
    tensors = {key: rule_tensor(i, key, shape) for i, (key, shape) in enumerate(keys)}
    return ({key: value for key, value in tensors.items() if key.startswith("features.")},
            {key: value for key, value in tensors.items() if key.startswith("lin")})


def images(seed: int, height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A smooth random image in [0, 1] and a shifted, noisy copy: [1, 3, H, W] each."""
    generator = torch.Generator().manual_seed(seed)
    coarse = torch.rand(1, 3, height // 8 + 2, width // 8 + 2, generator=generator)
    x = torch.nn.functional.interpolate(coarse, size=(height + 2, width + 2), mode="bicubic", align_corners=False).clamp(0, 1)
    y = (x[..., 1:-1, 2:] + 0.05 * torch.randn(1, 3, height, width, generator=generator)).clamp(0, 1)
    return x[..., 1:-1, 1:-1].contiguous(), y


def main() -> None:
    sys.modules["torchvision._meta_registrations"] = types.ModuleType("torchvision._meta_registrations")
    import lpips

    fixture: dict = {"seed_base": SEED_BASE, "nets": {}}
    for net in ("alex", "vgg"):
        model = lpips.LPIPS(net=net, pretrained=False, pnet_rand=True, verbose=False).eval()
        backbone = {key: value for key, value in model.state_dict().items() if key.startswith("net.")}
        torchvision_keys = [(f"features.{key.split('.', 2)[2]}", list(value.shape)) for key, value in backbone.items()]
        head_keys = [(f"lin{k}.model.1.weight", list(model.lins[k].model[1].weight.shape)) for k in range(len(model.lins))]
        keys = torchvision_keys + head_keys
        backbone_state, heads_state = rule_weights(keys)
        tensors = {**backbone_state, **heads_state}
        state = model.state_dict()
        for (key, _), package_key in zip(torchvision_keys, backbone):
            state[package_key] = tensors[key]
        for k in range(len(model.lins)):
            state[f"lins.{k}.model.1.weight"] = state[f"lin{k}.model.1.weight"] = tensors[f"lin{k}.model.1.weight"]
        model.load_state_dict(state)
        spatial = lpips.LPIPS(net=net, pretrained=False, pnet_rand=True, verbose=False, spatial=True).eval()
        spatial.load_state_dict(state)
        cases = []
        for seed, (height, width) in enumerate(((64, 64), (50, 70))):
            x, y = images(seed, height, width)
            static = torch.ones(1, 1, height, width, dtype=torch.bool)
            static[..., height // 4: height // 2, width // 3: 2 * width // 3] = False
            with torch.no_grad():
                distance = model(x, y, normalize=True).flatten()
                pasted = torch.where(static, x, y)
                distance_map = spatial(pasted, y, normalize=True)
                static_distance = distance_map[static].mean().reshape(1)
            cases.append({"x": x, "y": y, "static": static, "distance": distance, "static_map": distance_map,
                          "static_distance": static_distance})
        fixture["nets"][net] = {"keys": keys, "cases": cases}
    torch.save(fixture, OUT)
    print(f"wrote {OUT} ({OUT.stat().st_size // 1024} KiB)")


if __name__ == "__main__":
    main()
