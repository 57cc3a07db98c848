"""The training loss of the GMM and its pixel refiner: ``lambda_1 L1 + lambda_2 BCE + lambda_3 Dice``."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ggd_flow.motion.training_config import TrainConfig


def l1_loss(prob: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean absolute error of probabilities ``[B, H, W]`` against targets ``[B, H, W]`` in [0, 1]."""
    assert prob.shape == target.shape, (prob.shape, target.shape)
    return (prob - target).abs().mean()


def bce_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean binary entropy of ``sigmoid(logits)`` ``[B, H, W]`` against targets ``[B, H, W]``."""
    assert logits.shape == target.shape, (logits.shape, target.shape)
    return F.binary_cross_entropy_with_logits(logits, target)


def dice_loss(prob: torch.Tensor, target: torch.Tensor, smooth: float = 1.0) -> torch.Tensor:
    """Soft Dice loss ``1 - (2 sum(p t) + s) / (sum p + sum t + s)`` per sample, averaged over the batch.

    ``smooth`` keeps frames with an empty ground truth defined (and rewards an empty prediction).
    """
    assert prob.shape == target.shape and prob.ndim == 3, (prob.shape, target.shape)
    inter = (prob * target).sum(dim=(1, 2))
    total = prob.sum(dim=(1, 2)) + target.sum(dim=(1, 2))
    return (1 - (2 * inter + smooth) / (total + smooth)).mean()


def combined_loss(logits: torch.Tensor, target: torch.Tensor, config: TrainConfig) -> dict[str, torch.Tensor]:
    """``lambda_1 L1 + lambda_2 BCE + lambda_3 Dice`` of ``logits [B, H, W]`` vs ``target [B, H, W]``."""
    prob = torch.sigmoid(logits)
    parts = {"l1": l1_loss(prob, target), "bce": bce_loss(logits, target), "dice": dice_loss(prob, target)}
    parts["total"] = config.lambda_l1 * parts["l1"] + config.lambda_bce * parts["bce"] + config.lambda_dice * parts["dice"]
    return parts
