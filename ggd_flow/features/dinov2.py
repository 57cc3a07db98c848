"""DINOv2 vision transformer (Oquab et al., 2023), inference only, in the official checkpoint layout.

The module tree mirrors the official ``DinoVisionTransformer`` so that the published
``dinov2_vit{s,b,l}14[_reg4]_pretrain.pth`` files load with ``strict=True``: parameters
``cls_token``, ``pos_embed``, ``register_tokens`` (register variants only), ``mask_token`` (unused
at inference, kept for the key layout), ``patch_embed.proj``, ``blocks.<i>.{norm1, attn.qkv,
attn.proj, ls1.gamma, norm2, mlp.fc1, mlp.fc2, ls2.gamma}`` and ``norm``.

The position embedding is learnt for a square ``img_size / patch_size`` grid and is resampled
bicubically to the input's grid exactly as the official code does it: without registers with a
scale factor of ``(grid + 0.1) / M`` (a historical offset), with registers to the output size
with antialiasing. Both variants are selected by the config, not hard-coded.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ggd_flow.config import config_from_dict
from ggd_flow.features import load_state_dict_strict


@dataclass(frozen=True)
class DinoV2Config:
    """Architecture of one DINOv2 model (the keys of the parity fixtures' ``config``)."""

    patch_size: int = 14
    """Side of a square patch in pixels (stride of the patch embedding)."""
    embed_dim: int = 384
    """Token width D (384 ViT-S, 768 ViT-B, 1024 ViT-L)."""
    depth: int = 12
    """Number of transformer blocks."""
    num_heads: int = 6
    """Attention heads per block (D / 64 for the published models)."""
    img_size: int = 518
    """Training image side; the position embedding covers ``(img_size / patch_size)**2`` patches."""
    init_values: float | None = 1.0
    """Layer-scale initial value; None or 0 means the blocks have no layer scale (no ``ls*.gamma`` keys)."""
    num_register_tokens: int = 0
    """Extra learnt tokens after the class token (4 for the ``_reg`` models)."""
    interpolate_antialias: bool = False
    """Antialias when resampling the position embedding (True for the ``_reg`` models)."""
    interpolate_offset: float = 0.1
    """Offset added to the target grid in the resampling scale factor; 0 resamples to the exact size."""
    mlp_ratio: float = 4.0
    """Hidden width of the MLP relative to D."""

    @classmethod
    def from_dict(cls, config: dict) -> "DinoV2Config":
        return config_from_dict(cls, config, "the DINOv2 config", error=ValueError)

    @property
    def has_layer_scale(self) -> bool:
        return bool(self.init_values)


# The published hub models (https://github.com/facebookresearch/dinov2, hubconf): architecture and
# the file name torch.hub caches the weights under.
_VITS = dict(embed_dim=384, depth=12, num_heads=6)
_VITB = dict(embed_dim=768, depth=12, num_heads=12)
_VITL = dict(embed_dim=1024, depth=24, num_heads=16)
_REGISTERS = dict(num_register_tokens=4, interpolate_antialias=True, interpolate_offset=0.0)
DINOV2_MODELS: dict[str, tuple[DinoV2Config, str]] = {
    "dinov2_vits14": (DinoV2Config(**_VITS), "dinov2_vits14_pretrain.pth"),
    "dinov2_vits14_reg": (DinoV2Config(**_VITS, **_REGISTERS), "dinov2_vits14_reg4_pretrain.pth"),
    "dinov2_vitb14": (DinoV2Config(**_VITB), "dinov2_vitb14_pretrain.pth"),
    "dinov2_vitb14_reg": (DinoV2Config(**_VITB, **_REGISTERS), "dinov2_vitb14_reg4_pretrain.pth"),
    "dinov2_vitl14": (DinoV2Config(**_VITL), "dinov2_vitl14_pretrain.pth"),
    "dinov2_vitl14_reg": (DinoV2Config(**_VITL, **_REGISTERS), "dinov2_vitl14_reg4_pretrain.pth"),
}
"""``name -> (config, official checkpoint file name)``."""

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
"""DINOv2 was trained on RGB in [0, 1] normalised with the ImageNet channel statistics."""

LAYER_NORM_EPS = 1e-6


class PatchEmbed(nn.Module):
    """Non-overlapping ``p x p`` patches to D-dimensional tokens (one strided convolution)."""

    def __init__(self, patch_size: int, embed_dim: int):
        super().__init__()
        self.proj = nn.Conv2d(3, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, images: torch.Tensor) -> torch.Tensor:  # [B, 3, H, W] -> [B, H/p * W/p, D]
        return self.proj(images).flatten(2).transpose(1, 2)


class Attention(nn.Module):
    """Multi-head self-attention with a fused qkv projection."""

    def __init__(self, embed_dim: int, num_heads: int):
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(embed_dim, 3 * embed_dim)
        self.proj = nn.Linear(embed_dim, embed_dim)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:  # [B, T, D] -> [B, T, D]
        batch, count, dim = tokens.shape
        qkv = self.qkv(tokens).reshape(batch, count, 3, self.num_heads, dim // self.num_heads)
        query, key, value = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # each [B, heads, T, D / heads]
        attended = F.scaled_dot_product_attention(query, key, value)
        return self.proj(attended.transpose(1, 2).reshape(batch, count, dim))


class Mlp(nn.Module):
    def __init__(self, embed_dim: int, hidden_dim: int):
        super().__init__()
        self.fc1 = nn.Linear(embed_dim, hidden_dim)
        self.fc2 = nn.Linear(hidden_dim, embed_dim)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:  # [B, T, D] -> [B, T, D]
        return self.fc2(F.gelu(self.fc1(tokens)))


class LayerScale(nn.Module):
    """Per-channel learnt scale of a residual branch."""

    def __init__(self, embed_dim: int, init_value: float):
        super().__init__()
        self.gamma = nn.Parameter(torch.full((embed_dim,), float(init_value)))

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return tokens * self.gamma


class Block(nn.Module):
    """Pre-norm transformer block: ``x + ls1(attn(norm1(x)))``, then ``x + ls2(mlp(norm2(x)))``."""

    def __init__(self, config: DinoV2Config):
        super().__init__()
        dim = config.embed_dim
        self.norm1 = nn.LayerNorm(dim, eps=LAYER_NORM_EPS)
        self.attn = Attention(dim, config.num_heads)
        self.ls1 = LayerScale(dim, config.init_values) if config.has_layer_scale else nn.Identity()
        self.norm2 = nn.LayerNorm(dim, eps=LAYER_NORM_EPS)
        self.mlp = Mlp(dim, int(dim * config.mlp_ratio))
        self.ls2 = LayerScale(dim, config.init_values) if config.has_layer_scale else nn.Identity()

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:  # [B, T, D] -> [B, T, D]
        tokens = tokens + self.ls1(self.attn(self.norm1(tokens)))
        return tokens + self.ls2(self.mlp(self.norm2(tokens)))


class DinoVisionTransformer(nn.Module):
    """DINOv2 backbone. ``forward`` gives the normed patch tokens of the last block as a feature map.

    Parameters are created empty (zeros): a model is only meaningful once a checkpoint is loaded,
    which :func:`build_dinov2` always does.
    """

    def __init__(self, config: DinoV2Config):
        super().__init__()
        self.config = config
        dim = config.embed_dim
        trained_grid = config.img_size // config.patch_size
        # Registration order gives the official state_dict key order.
        self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, trained_grid * trained_grid + 1, dim))
        self.register_tokens = (
            nn.Parameter(torch.zeros(1, config.num_register_tokens, dim)) if config.num_register_tokens else None
        )
        self.mask_token = nn.Parameter(torch.zeros(1, dim))
        self.patch_embed = PatchEmbed(config.patch_size, dim)
        self.blocks = nn.ModuleList(Block(config) for _ in range(config.depth))
        self.norm = nn.LayerNorm(dim, eps=LAYER_NORM_EPS)

    def position_embedding(self, grid_hw: tuple[int, int]) -> torch.Tensor:
        """Position embedding ``[1, 1 + h * w, D]`` (class token first) for a ``grid_hw`` patch grid."""
        grid_h, grid_w = grid_hw
        trained = self.pos_embed.shape[1] - 1
        side = math.isqrt(trained)
        if grid_h == grid_w == side:
            return self.pos_embed
        dim = self.pos_embed.shape[-1]
        table = self.pos_embed.float()
        square = table[:, 1:].reshape(1, side, side, dim).permute(0, 3, 1, 2)  # [1, D, M, M]
        offset = self.config.interpolate_offset
        if offset:
            # The official models trained without registers resample with this scale factor (not
            # the output size); bicubic weights depend on it, so it is reproduced exactly.
            size_or_scale = {"scale_factor": ((grid_h + offset) / side, (grid_w + offset) / side)}
        else:
            size_or_scale = {"size": (grid_h, grid_w)}
        resampled = F.interpolate(square, mode="bicubic", antialias=self.config.interpolate_antialias, **size_or_scale)
        assert resampled.shape[-2:] == (grid_h, grid_w), f"position embedding resampled to {tuple(resampled.shape)}"
        patches = resampled.permute(0, 2, 3, 1).reshape(1, grid_h * grid_w, dim)
        return torch.cat([table[:, :1], patches], dim=1).to(self.pos_embed.dtype)

    def normed_tokens(self, images: torch.Tensor) -> torch.Tensor:
        """All tokens after the last block and the final norm: ``[B, 1 + R + h * w, D]``
        (class token, R register tokens, then patches in row-major order)."""
        return self.intermediate_tokens(images, (self.config.depth - 1,))[0]

    def intermediate_tokens(self, images: torch.Tensor, layers: tuple[int, ...]) -> list[torch.Tensor]:  # [B, 3, H, W] -> [B, T, D] each
        """The tokens after each block of ``layers`` (0-based, increasing), each through the final
        norm as the official ``get_intermediate_layers(..., norm=True)`` does: one ``[B, 1 + R + h * w, D]``
        per layer, laid out as :meth:`normed_tokens`. Blocks after the last one asked for do not run."""
        batch, channels, height, width = images.shape
        patch = self.config.patch_size
        assert channels == 3 and height % patch == 0 and width % patch == 0, (
            f"images must be [B, 3, H, W] with H, W multiples of {patch}, got {tuple(images.shape)}"
        )
        assert list(layers) == sorted(set(layers)) and 0 <= layers[0] and layers[-1] < len(self.blocks), (
            f"layers must be increasing block indices below {len(self.blocks)}, got {layers}"
        )
        tokens = torch.cat([self.cls_token.expand(batch, -1, -1), self.patch_embed(images)], dim=1)
        tokens = tokens + self.position_embedding((height // patch, width // patch))
        if self.register_tokens is not None:
            # Registers carry no position embedding: they go in after it is added.
            tokens = torch.cat([tokens[:, :1], self.register_tokens.expand(batch, -1, -1), tokens[:, 1:]], dim=1)
        outputs = []
        for index, block in enumerate(self.blocks[: layers[-1] + 1]):
            tokens = block(tokens)
            if index in layers:
                outputs.append(self.norm(tokens))
        return outputs

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """``images [B, 3, H, W]`` (ImageNet-normalised RGB) -> normed patch tokens ``[B, D, H/p, W/p]``."""
        batch, _, height, width = images.shape
        patch = self.config.patch_size
        first_patch = 1 + self.config.num_register_tokens
        patches = self.normed_tokens(images)[:, first_patch:]  # [B, h * w, D]
        return patches.reshape(batch, height // patch, width // patch, -1).permute(0, 3, 1, 2)


    def fused_for_inference(self) -> "DinoVisionTransformer":
        """A copy with each LayerScale folded into the linear layer before it (``proj`` and
        ``fc2``: ``gamma * (W x + b) = (gamma W) x + gamma b``): one memory pass less per residual
        branch, the same function up to rounding. Its state dict has no ``gamma`` keys, so it is for
        running, not for saving."""
        fused = copy.deepcopy(self).eval()
        with torch.no_grad():
            for block in fused.blocks:
                for scale_name, linear in (("ls1", block.attn.proj), ("ls2", block.mlp.fc2)):
                    scale = getattr(block, scale_name)
                    if isinstance(scale, LayerScale):
                        linear.weight.mul_(scale.gamma[:, None])
                        linear.bias.mul_(scale.gamma)
                        setattr(block, scale_name, nn.Identity())
        return fused


def build_dinov2(config: dict, state_dict: dict, source: str = "the given state_dict") -> DinoVisionTransformer:
    """A DINOv2 model of architecture ``config`` (keys of :class:`DinoV2Config`) with the weights
    ``state_dict`` (official key layout, loaded strictly), in eval mode. ``source`` names the
    checkpoint in the error raised when its keys or shapes do not fit."""
    model = DinoVisionTransformer(DinoV2Config.from_dict(config))
    load_state_dict_strict(model, state_dict, source)
    return model.eval()
