"""The generalizable motion model (GMM): attention of the current patch features over a FIFO queue.

For frame ``t`` with patch features ``x_t`` (``[H', W', C]``, optionally with a geometric motion cue
appended per patch), the queue ``Q_t`` holds the inputs of frames ``t-L .. t-1`` (zero maps before
the sequence start). Queries come from ``x_t``, keys and values from all ``L * H' * W'`` queued
positions. A dynamic head ``D`` and a static head ``S`` modulate the attended map::

    F_attn = softmax(Q K^T / sqrt(d)) V  per head                (:func:`cross_attention`)
    F_enh = F_attn * (1 + alpha * D) * (1 - alpha * S)          (:func:`enhance`; alpha learnable, starts at 0.5)
    logit = FFN(F_enh W_enh + x_t)                               (one logit per patch)

:func:`upsample_logits` takes the logits to the frame size; the sigmoid and the binarisation live in
:mod:`ggd_flow.motion.infer`.

Optionally (``mask_feedback``) the current token also gets the model's own motion probability of
frame ``t-1`` per patch (zeros at the sequence start): a recurrent memory that lets an object that
moved and then stopped stay dynamic far beyond the L-frame queue. It stays causal: frame t's
output depends on outputs of earlier frames only.

Keys and values of a queued frame depend on the frame only, plus an additive per-slot term (the
queue-slot encoding is a learned vector per slot added after the projection, which equals adding
an embedding before a linear projection). So :class:`GMMStream` projects every frame once and
keeps the projections in a ring buffer; :meth:`GMM.forward` is the plain batched reference.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass
from typing import Iterable, Iterator

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from ggd_flow.config import config_from_dict
from ggd_flow.errors import InputDataError
from ggd_flow.motion.cue_encoding import GMM_FRAME_FLOOR, relative_to_frame, relative_to_median, signed_log
from ggd_flow.motion.masks import QUEUE_PADDINGS


@dataclass(frozen=True)
class GMMConfig:
    """Architecture of the GMM (stored in every checkpoint)."""

    feature_dim: int = 128
    """C: channels of the backbone's patch features (128 for ALIKE-n, 384 for DINOv2 ViT-S/14)."""
    cue_channels: int = 2
    """Channels of the geometric motion cue per patch (ego-motion residual dx, dy); 0 = the paper's features-only model."""
    queue_length: int = 12
    """L: feature maps of previous frames in the FIFO queue (0 = no temporal attention)."""
    queue_stride: int = 1
    """Frames between queued frames: the queue holds t-1, t-1-s, ..., t-1-s(L-1) (memory of s(L-1)+1 frames)."""
    model_dim: int = 64
    """Width of tokens, queries, keys and values."""
    heads: int = 4
    """Attention heads (must divide model_dim)."""
    use_enhancer: bool = True
    """Apply the dynamic/static heads: F_enh = F_attn (1 + alpha D)(1 - alpha S); False: F_enh = F_attn."""
    alpha_init: float = 0.5
    """Initial value of the learnable enhancer gain alpha."""
    positional_encoding: bool = True
    """Add a fixed 2-D sine/cosine encoding of the patch position to queries and keys."""
    slot_encoding: bool = True
    """Add a learned key and value vector per queue slot (how old a queued frame is)."""
    ffn_hidden: int = 64
    """Hidden width of the per-patch feed-forward head."""
    ffn_layers: int = 2
    """Hidden layers of the feed-forward head (each Linear + GELU) before the final Linear to one logit."""
    spatial_kernel: int = 3
    """Kernel of a residual depthwise convolution over the patch grid before the head (0 = none)."""
    cue_scale: float = 2.0
    """Cue values (units of 1 % of the image diagonal) are mapped by sign(c) * log1p(|c| / cue_scale)."""
    cue_frame_norm: bool = True
    """Also give the model the cue divided by its per-frame mean magnitude (robust to camera speed)."""
    cue_median_floor: float | None = None
    """Cue units: also give the model the cue divided by (its per-frame median magnitude + this), log-
    compressed (``cue_encoding.relative_to_median``): the mean's 0.5-unit floor hides slow movers (a camel
    at 0.4 units over a 0.02-unit background reads 0.7), the median ignores up to half the frame moving;
    None: off (checkpoints before the option)."""
    dropout: float = 0.1
    """Dropout on tokens and inside the head during training."""
    mask_feedback: bool = False
    """Add the previous frame's predicted probability per patch (a learned embedding of it) to the
    current token: memory for movers that stop. Trained by unrolling a few frames on the model's own
    outputs (``TrainConfig.feedback_steps``). False here so that checkpoints from before the option
    load unchanged; the catalog's default turns it on."""

    def __post_init__(self) -> None:
        if self.model_dim % self.heads:
            raise ValueError(f"GMMConfig.model_dim={self.model_dim} is not a multiple of heads={self.heads}")
        if self.queue_length < 0 or self.queue_stride < 1 or self.feature_dim < 1 or self.cue_channels < 0:
            raise ValueError(f"invalid GMMConfig sizes: {self}")
        if self.cue_median_floor is not None and not self.cue_median_floor > 0:
            raise ValueError(f"GMMConfig.cue_median_floor must be None or > 0 cue units, got {self.cue_median_floor}")

    @property
    def cue_inputs(self) -> int:
        """Model input channels the cue becomes (:meth:`GMM.transform_cue`)."""
        return self.cue_channels * (1 + self.cue_frame_norm + (self.cue_median_floor is not None))

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "GMMConfig":
        return config_from_dict(cls, values, "the GMM config", error=ValueError)


def cross_attention(
    queries: torch.Tensor,  # [B, N, D] projected queries of the current frame's N positions
    keys: torch.Tensor,  # [B, M, D] projected keys of the M queued positions
    values: torch.Tensor,  # [B, M, D] projected values of the M queued positions
    heads: int,
) -> torch.Tensor:  # [B, N, D] F_attn before the output projection, heads concatenated
    """Multi-head scaled dot-product attention of the current frame over the queue.

    The channels split into ``heads`` groups of ``d = D / heads``; for each group h::

        F_attn^h = softmax(Q^h (K^h)^T / sqrt(d)) V^h          (softmax over the M queued positions)

    and ``F_attn = [F_attn^1, ..., F_attn^heads]`` (concatenated along the channels).
    """
    b, n, dim = queries.shape
    m = keys.shape[1]
    assert keys.shape == values.shape == (b, m, dim), f"keys/values must be [B, M, {dim}], got {keys.shape}, {values.shape}"
    assert dim % heads == 0, f"{dim} channels do not split into {heads} heads"
    split = dim // heads
    attended = F.scaled_dot_product_attention(
        queries.reshape(b, n, heads, split).transpose(1, 2),
        keys.reshape(b, m, heads, split).transpose(1, 2),
        values.reshape(b, m, heads, split).transpose(1, 2),
    )  # [B, heads, N, d]
    return attended.transpose(1, 2).reshape(b, n, dim)


def enhance(
    attended: torch.Tensor,  # [..., D] F_attn
    dynamic: torch.Tensor,  # [..., D] D, the dynamic head's output in [0, 1]
    static: torch.Tensor,  # [..., D] S, the static head's output in [0, 1]
    alpha: torch.Tensor | float,  # the learnable gain
) -> torch.Tensor:  # [..., D] F_enh
    """The motion enhancer: ``F_enh = F_attn ⊙ (1 + alpha D) ⊙ (1 − alpha S)`` (elementwise).

    D amplifies channels the dynamic head finds moving, S damps those the static head finds static;
    with D = 1 and S = 0 the output is ``(1 + alpha) F_attn``.
    """
    return attended * (1 + alpha * dynamic) * (1 - alpha * static)


def upsample_logits(logits: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bilinear upsampling of patch logits ``[B, H', W']`` to ``[B, *size]`` (the frame size)."""
    return F.interpolate(logits[:, None], size=size, mode="bilinear", align_corners=False)[:, 0]


@functools.lru_cache(maxsize=16)
def sine_positions(height: int, width: int, dim: int, device=None, dtype=None) -> torch.Tensor:
    """Fixed 2-D sine/cosine encoding ``[H, W, dim]``: half the channels encode rows, half columns.

    Cached per grid (the stream needs it twice per frame); callers must not modify it in place.
    """
    quarter = dim // 4
    freqs = torch.exp(-math.log(100.0) * torch.arange(quarter, device=device, dtype=torch.float64) / max(quarter, 1))
    rows = torch.arange(height, device=device, dtype=torch.float64)[:, None] * freqs  # [H, dim/4]
    cols = torch.arange(width, device=device, dtype=torch.float64)[:, None] * freqs  # [W, dim/4]
    row_enc = torch.cat([rows.sin(), rows.cos()], dim=1)[:, None, :].expand(height, width, 2 * quarter)
    col_enc = torch.cat([cols.sin(), cols.cos()], dim=1)[None, :, :].expand(height, width, 2 * quarter)
    enc = torch.cat([row_enc, col_enc], dim=2)
    enc = F.pad(enc, (0, dim - enc.shape[-1]))
    return enc.to(dtype or torch.get_default_dtype())


class GMM(nn.Module):
    """The motion model. ``forward`` is the batched reference path; see :class:`GMMStream` for inference."""

    def __init__(self, config: GMMConfig):
        super().__init__()
        self.config = config
        d = config.model_dim
        self.input_proj = nn.Linear(config.feature_dim + config.cue_inputs, d)
        self.input_norm = nn.LayerNorm(d)
        self.token_dropout = nn.Dropout(config.dropout)
        self.prior_proj = nn.Linear(1, d) if config.mask_feedback else None
        self.query_proj = nn.Linear(d, d)
        self.key_proj = nn.Linear(d, d, bias=False)
        self.value_proj = nn.Linear(d, d, bias=False)
        self.attn_out = nn.Linear(d, d)
        # Per-slot key/value offsets: slot 0 is the oldest queued frame (t-1-s(L-1)), slot L-1 is t-1.
        # Without slot encoding they stay zero buffers, so both paths add them unconditionally.
        for name in ("slot_keys", "slot_values"):
            zeros = torch.zeros(config.queue_length, d)
            if config.slot_encoding:
                self.register_parameter(name, nn.Parameter(zeros))
            else:
                self.register_buffer(name, zeros)
        if config.use_enhancer:
            self.dynamic_head = nn.Linear(2 * d, d)
            self.static_head = nn.Linear(2 * d, d)
            self.alpha = nn.Parameter(torch.tensor(float(config.alpha_init)))
        self.enhanced_proj = nn.Linear(d, d)  # W_enh
        self.head_norm = nn.LayerNorm(d)
        self.spatial = (
            nn.Conv2d(d, d, config.spatial_kernel, padding=config.spatial_kernel // 2, groups=d)
            if config.spatial_kernel
            else None
        )
        layers: list[nn.Module] = []
        width = d
        for _ in range(config.ffn_layers):
            layers += [nn.Linear(width, config.ffn_hidden), nn.GELU(), nn.Dropout(config.dropout)]
            width = config.ffn_hidden
        layers.append(nn.Linear(width, 1))
        self.ffn = nn.Sequential(*layers)

    # -- building blocks shared by the reference and streaming paths ---------------------------
    def check_inputs(self, features: torch.Tensor, cue: torch.Tensor | None, what: str) -> None:
        """Assert ``features [..., H', W', C]`` and ``cue [..., H', W', K]`` match the config."""
        c = self.config
        if features.shape[-1] != c.feature_dim:
            raise InputDataError(
                f"GMM {what}: features have {features.shape[-1]} channels, the model expects {c.feature_dim} "
                "(a model trained for another backbone?)"
            )
        if c.cue_channels:
            if cue is None:
                raise InputDataError(f"GMM {what}: the model needs a {c.cue_channels}-channel motion cue (run the flow stage)")
            if cue.shape != features.shape[:-1] + (c.cue_channels,):
                raise InputDataError(
                    f"GMM {what}: cue shape {tuple(cue.shape)} does not match features {tuple(features.shape)} "
                    f"with {c.cue_channels} cue channels"
                )
        elif cue is not None:
            raise InputDataError(f"GMM {what}: the model is features-only (cue_channels=0) but a cue was given")

    def transform_cue(self, cue: torch.Tensor) -> torch.Tensor:
        """``cue [..., H', W', K]`` (cue units, 1 % of the image diagonal) -> model cue inputs
        ``[..., H', W', config.cue_inputs]`` (the GMM's encoding, :mod:`ggd_flow.motion.cue_encoding`)."""
        c = self.config
        encoded = [signed_log(cue, c.cue_scale)]
        magnitude = cue.norm(dim=-1, keepdim=True)  # [..., H', W', 1]
        if c.cue_frame_norm:
            encoded.append(signed_log(relative_to_frame(cue, magnitude, (-3, -2), GMM_FRAME_FLOOR)))
        if c.cue_median_floor is not None:
            encoded.append(signed_log(relative_to_median(cue, magnitude, c.cue_median_floor)))
        return torch.cat(encoded, dim=-1)

    def embed(self, features: torch.Tensor, cue: torch.Tensor | None) -> torch.Tensor:
        """``features [..., H', W', C]``, ``cue [..., H', W', K]`` -> tokens ``x [..., H', W', D]``."""
        inputs = features if cue is None else torch.cat([features, self.transform_cue(cue)], dim=-1)
        return self.token_dropout(self.input_norm(self.input_proj(inputs)))

    def add_prior(self, tokens: torch.Tensor, prior: torch.Tensor | None) -> torch.Tensor:
        """Current-frame tokens ``[B, H', W', D]`` plus, with mask feedback, the embedding of
        ``prior [B, H', W']`` (probability of frame t-1 per patch, in [0, 1]). Queued frames never
        get it, so their cached keys and values stay those of :meth:`embed`."""
        if self.prior_proj is None:
            if prior is not None:
                raise InputDataError("GMM: a previous-frame probability was given but the model has no mask feedback")
            return tokens
        if prior is None or prior.shape != tokens.shape[:-1]:
            raise InputDataError(
                f"GMM: the model uses mask feedback and needs the previous frame's probability "
                f"{tuple(tokens.shape[:-1])}, got {None if prior is None else tuple(prior.shape)}"
            )
        return tokens + self.prior_proj(prior[..., None].to(tokens.dtype))

    def positions(self, height: int, width: int, like: torch.Tensor) -> torch.Tensor:
        """Positional encoding ``[H', W', D]`` (zeros when disabled)."""
        if not self.config.positional_encoding:
            return torch.zeros(height, width, self.config.model_dim, dtype=like.dtype, device=like.device)
        return sine_positions(height, width, self.config.model_dim, like.device, like.dtype)

    def project_kv(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Slot-free key and value projections of one frame: tokens ``[B, H', W', D]`` -> ``[B, H'W', D]`` each."""
        b, h, w, d = tokens.shape
        keys = self.key_proj(tokens + self.positions(h, w, tokens)).reshape(b, h * w, d)
        values = self.value_proj(tokens).reshape(b, h * w, d)
        return keys, values

    def head(self, tokens: torch.Tensor, keys: torch.Tensor | None, values: torch.Tensor | None) -> torch.Tensor:
        """Attention over the queue and the per-patch head.

        tokens: [B, H', W', D] current frame; keys, values: [B, L, H'W', D] with slot offsets already
        added (None when L = 0). Returns logits [B, H', W'].
        """
        b, h, w, d = tokens.shape
        c = self.config
        if keys is None:
            attended = tokens.new_zeros(b, h * w, d)
        else:
            assert keys.shape == values.shape == (b, c.queue_length, h * w, d), (keys.shape, tokens.shape)
            queries = self.query_proj(tokens + self.positions(h, w, tokens)).reshape(b, h * w, d)
            attended = cross_attention(
                queries, keys.reshape(b, c.queue_length * h * w, d), values.reshape(b, c.queue_length * h * w, d), c.heads
            )
            attended = self.attn_out(attended)
        attended = attended.reshape(b, h, w, d)  # F_attn
        if c.use_enhancer:
            joint = torch.cat([tokens, attended], dim=-1)
            dynamic = torch.sigmoid(self.dynamic_head(joint))  # D [B, H', W', D]
            static = torch.sigmoid(self.static_head(joint))  # S [B, H', W', D]
            attended = enhance(attended, dynamic, static, self.alpha)  # F_enh
        hidden = self.head_norm(self.enhanced_proj(attended) + tokens)  # [B, H', W', D]
        if self.spatial is not None:
            hidden = hidden + self.spatial(hidden.permute(0, 3, 1, 2)).permute(0, 2, 3, 1)
        return self.ffn(hidden).squeeze(-1)

    # -- reference path ----------------------------------------------------------------------
    def forward(
        self,
        current: torch.Tensor,  # [B, H', W', C] features of frame t
        queue: torch.Tensor,  # [B, L, H', W', C] features of frames t-1-s(L-1), ..., t-1-s, t-1 (zeros before the start)
        current_cue: torch.Tensor | None = None,  # [B, H', W', K]
        queue_cue: torch.Tensor | None = None,  # [B, L, H', W', K]
        prior: torch.Tensor | None = None,  # [B, H', W'] probability of frame t-1 (mask feedback only)
    ) -> torch.Tensor:
        """Logits ``[B, H', W']`` of frame t; every queued frame is projected here (no caching)."""
        c = self.config
        if current.ndim != 4:
            raise InputDataError(f"GMM forward: current features must be [B, H', W', C], got {tuple(current.shape)}")
        b, h, w, _ = current.shape
        if queue.shape[:2] != (b, c.queue_length) or queue.shape[2:] != current.shape[1:]:
            raise InputDataError(
                f"GMM forward: queue must be [B={b}, L={c.queue_length}, {h}, {w}, {c.feature_dim}], got {tuple(queue.shape)}"
            )
        self.check_inputs(current, current_cue, "current frame")
        self.check_inputs(queue, queue_cue, "queue")
        tokens = self.add_prior(self.embed(current, current_cue), prior)
        if c.queue_length == 0:
            return self.head(tokens, None, None)
        queue_tokens = self.embed(queue, queue_cue).reshape(b * c.queue_length, h, w, c.model_dim)
        keys, values = self.project_kv(queue_tokens)
        keys = keys.reshape(b, c.queue_length, h * w, -1) + self.slot_keys[None, :, None, :]
        values = values.reshape(b, c.queue_length, h * w, -1) + self.slot_values[None, :, None, :]
        return self.head(tokens, keys, values)


class GMMStream:
    """Causal inference over one sequence: feed frames in order, get each frame's logits.

    Each frame's key/value projections are computed once, when the frame arrives, and kept in a
    ring buffer of the last ``s (L - 1) + 1`` frames (s = queue_stride), of which every s-th is
    queued; the buffer starts filled with the projections of a zero feature map (``queue_padding``
    "zeros", as in training) or, with "first", with those of frame 0 itself, given frame 1's cue
    once it arrives, so that the queue before the sequence start looks like a scene that stood
    still rather than like nothing at all (docs/gmm.md, "Static scenes and the start of a
    sequence"). With mask feedback the stream also keeps the last output probability and feeds it
    to the next frame.
    """

    def __init__(self, model: GMM, grid: tuple[int, int], queue_padding: str = "zeros"):
        if queue_padding not in QUEUE_PADDINGS:
            raise ValueError(f"queue_padding is {queue_padding!r}; use one of {list(QUEUE_PADDINGS)}")
        self.model = model
        self.grid = (int(grid[0]), int(grid[1]))
        self.queue_padding = queue_padding
        self.first_features: torch.Tensor | None = None  # [H', W', C] frame 0's, for "first" padding
        c = model.config
        h, w = self.grid
        param = next(model.parameters())
        self.ring = c.queue_stride * (c.queue_length - 1) + 1 if c.queue_length else 0  # R frames remembered
        self.cache_keys = param.new_zeros(self.ring, h * w, c.model_dim)  # ring buffer [R, H'W', D]
        self.cache_values = param.new_zeros(self.ring, h * w, c.model_dim)
        self.next_slot = 0  # ring position the next frame overwrites (= the oldest remembered frame)
        self.frames_seen = 0
        self.previous_prob = param.new_zeros(1, h, w) if c.mask_feedback else None  # nothing known before frame 0
        if c.queue_length:
            zero_features = param.new_zeros(1, h, w, c.feature_dim)
            zero_cue = param.new_zeros(1, h, w, c.cue_channels) if c.cue_channels else None
            with torch.no_grad():
                keys, values = model.project_kv(model.embed(zero_features, zero_cue))
            self.cache_keys[:] = keys[0]
            self.cache_values[:] = values[0]

    @torch.no_grad()
    def step(self, features: torch.Tensor, cue: torch.Tensor | None = None) -> torch.Tensor:
        """features ``[H', W', C]``, cue ``[H', W', K]`` of the next frame -> logits ``[H', W']``."""
        model, c = self.model, self.model.config
        if tuple(features.shape[:2]) != self.grid or features.ndim != 3:
            raise InputDataError(
                f"GMM stream: frame {self.frames_seen} features {tuple(features.shape)} are not on the "
                f"{self.grid} patch grid the stream was started with",
                frame=self.frames_seen,
            )
        model.check_inputs(features, cue, f"frame {self.frames_seen}")
        frame_tokens = model.embed(features[None], None if cue is None else cue[None])  # [1, H', W', D], as queued
        tokens = model.add_prior(frame_tokens, self.previous_prob)
        keys = values = None
        if c.queue_length and self.queue_padding == "first" and self.frames_seen < 2:
            # Frame 0 is queued against copies of itself; at frame 1 the copies (every slot still holds
            # one) get frame 1's cue, since frame 0 has none (no previous frame) and a queue whose cue
            # is zero everywhere makes any residual of the current frame, parallax included, look new.
            if self.frames_seen == 0:
                self.first_features = features
            padding = model.embed(self.first_features[None], None if cue is None else cue[None])
            padded_keys, padded_values = model.project_kv(padding)
            self.cache_keys[:] = padded_keys[0]
            self.cache_values[:] = padded_values[0]
        if c.queue_length:
            # Chronological ring position k holds frame t-R+k; the queue is k = 0, s, ..., s(L-1) (the last is t-1).
            chronological = (torch.arange(self.ring) + self.next_slot) % self.ring
            order = chronological[:: c.queue_stride]  # [L]
            keys = (self.cache_keys[order] + model.slot_keys[:, None, :])[None]
            values = (self.cache_values[order] + model.slot_values[:, None, :])[None]
        logits = model.head(tokens, keys, values)[0]
        if c.queue_length:
            new_keys, new_values = model.project_kv(frame_tokens)
            self.cache_keys[self.next_slot] = new_keys[0]
            self.cache_values[self.next_slot] = new_values[0]
            self.next_slot = (self.next_slot + 1) % self.ring
        if c.mask_feedback:
            self.previous_prob = torch.sigmoid(logits)[None]
        self.frames_seen += 1
        return logits


def stream_logits(
    model: GMM,
    features: Iterable[np.ndarray],  # yields [H', W', C] per frame, in order
    cues: Iterable[np.ndarray] | None,  # yields [H', W', K] per frame, or None for a features-only model
    queue_padding: str = "zeros",
) -> Iterator[torch.Tensor]:  # yields [H', W'] patch logits per frame
    """A sequence through :class:`GMMStream` (with that ``queue_padding``), causally: frame t's
    logits are yielded before frame t+1 is read."""
    stream: GMMStream | None = None
    cue_iter = iter(cues) if cues is not None else None
    for index, frame_features in enumerate(features):
        frame_features = torch.as_tensor(np.asarray(frame_features, np.float32))
        cue = None
        if cue_iter is not None:
            try:
                cue = torch.as_tensor(np.asarray(next(cue_iter), np.float32))
            except StopIteration:
                raise InputDataError(f"the motion cue ends before frame {index}; rerun the flow stage", frame=index) from None
        if stream is None:
            stream = GMMStream(model, tuple(frame_features.shape[:2]), queue_padding)
        yield stream.step(frame_features, cue)
