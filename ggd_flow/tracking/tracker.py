"""The tracking frontend and backend around the bundle adjustment (DROID-SLAM's structure).

Frames stream in once, in order. A frame becomes a keyframe when the mean static flow from the last
keyframe exceeds ``motion_threshold`` or ``keyframe_every`` frames have passed; each new keyframe is
linked both ways to its ``temporal_radius`` predecessors, and the last ``window`` keyframes are
optimised (frontend). At the end all keyframes are optimised together, with proximity edges to older
keyframes that still overlap (backend). Every other frame gets the SE(3) interpolation of its two
keyframes' poses, refined against them with their depths held (motion-only).

Poses are camera-to-world (``ggd_flow.geometry``). Without a metric depth prior the scale is the solver's:
mean inverse depth 1 over the first window. A relative prior (inverse depth up to a scale and shift per frame)
gets each keyframe's scale and shift fitted against the current inverse depth inside the optimisation
(``ggd_flow.depth.alignment``, docs/depth.md).
"""

from __future__ import annotations

import logging
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import torch

from ggd_flow.depth.alignment import fit_scale_shift
from ggd_flow.geometry_torch import se3_exp, se3_log
from ggd_flow.motion.flow import to_gray
from ggd_flow.tracking.bundle_adjustment import (
    Damping,
    DepthPrior,
    Graph,
    apply_update,
    gauss_newton_step,
    motion_only_step,
    normalise_scale,
    normalised_rays,
    reproject,
    robust_weights,
    total_cost,
)
from ggd_flow.tracking.config import TrackingConfig
from ggd_flow.tracking.correspondence import Correspondences, CorrespondenceSource, DisCorrespondences, grid_pixels, pool_to_cells

log = logging.getLogger("ggd_flow.tracking")
DTYPE = torch.float64
"""The solver runs in float64: the reduced systems are small and badly scaled early on."""


@dataclass
class _Frame:
    """What the tracker keeps of one frame."""

    index: int
    gray: np.ndarray  # [H, W] uint8 (dropped for non-keyframes once refined)
    static: np.ndarray  # [Hg, Wg] float32 static weight per grid cell
    prior: np.ndarray | None  # [Hg, Wg] float32 prior inverse depth (relative prior: as predicted), 0 where unknown
    links: list[tuple[int, np.ndarray, np.ndarray]] = field(default_factory=list)
    """Non-keyframes: (keyframe number, target [P, 2], weight [P]) from that keyframe into this frame."""


@dataclass
class TrackingResult:
    poses: np.ndarray  # [N, 4, 4] float64 camera-to-world, one per frame
    keyframe_frames: np.ndarray  # [K] int64 frame index of each keyframe
    keyframe_inverse_depth: np.ndarray  # [K, Hg, Wg] float32
    keyframe_confidence: np.ndarray  # [K, Hg, Wg] float32, sum of the observations' final weights
    keyframe_residual: np.ndarray  # [K] float64 weighted mean reprojection error (px) of edges leaving it
    grid_pixels: np.ndarray  # [Hg, Wg, 2] float32 (u, v) of the depth samples
    log: list[dict]
    warnings: list[str]
    metric_scale: bool
    """True when a metric depth prior fixed the scale (metres); False: the solver's normalised scale."""
    prior_affine: np.ndarray | None = None
    """Relative prior only: [K, 2] float64 (scale, shift) per keyframe, inverse depth = scale * relative + shift;
    NaN for a keyframe whose fit never succeeded (its prior stayed out)."""


class Tracker:
    """Feed frames with ``add_frame`` in order, then call ``finish``."""

    def __init__(
        self,
        config: TrackingConfig,
        intrinsics: np.ndarray,  # [3, 3] of the frames
        frame_hw: tuple[int, int],
        correspondences: CorrespondenceSource | None = None,
        relative_prior: bool = False,
    ):
        """``relative_prior``: the priors given to :meth:`add_frame` are relative inverse depth (up to a scale and
        shift per frame, e.g. Depth Anything V2's relative head), not metres."""
        assert intrinsics.shape == (3, 3), f"intrinsics are 3x3, got {intrinsics.shape}"
        self.config = config
        self.device = torch.device(config.device)
        self.frame_hw = tuple(frame_hw)
        self.grid = grid_pixels(self.frame_hw, config.grid_stride)  # [Hg, Wg, 2]
        self.grid_hw = self.grid.shape[:2]
        self.intrinsics = torch.tensor([intrinsics[0, 0], intrinsics[1, 1], intrinsics[0, 2], intrinsics[1, 2]], dtype=DTYPE, device=self.device)
        self.rays = normalised_rays(torch.as_tensor(self.grid.reshape(-1, 2), dtype=DTYPE, device=self.device), self.intrinsics)
        self.correspondences = correspondences or DisCorrespondences(
            config.grid_stride, config.consistency_sigma, config.flow_preset, config.flow_finest_scale
        )
        self.keyframes: list[_Frame] = []
        self.poses = torch.zeros(0, 4, 4, dtype=DTYPE, device=self.device)  # keyframe poses
        self.inverse_depth = torch.zeros(0, len(self.rays), dtype=DTYPE, device=self.device)
        self.edges: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        """(i, j) keyframe numbers -> (target [P, 2], weight [P]) of grid pixels of i seen in j."""
        self.pending: list[_Frame] = []  # non-keyframes since the last keyframe
        self.others: list[_Frame] = []  # non-keyframes whose next keyframe exists
        self.frame_count = 0
        self.log: list[dict] = []
        self.warnings: list[str] = []
        self.initialised = False
        self.has_prior = config.depth_prior != "none"
        self.relative_prior = self.has_prior and relative_prior
        self.metric_prior = self.has_prior and not relative_prior
        """Only a metric prior fixes the scale; a relative one leaves it a gauge, like no prior."""
        self.prior_affine = torch.zeros(0, 2, dtype=DTYPE, device=self.device)
        """Relative prior: (scale, shift) per keyframe; NaN until the first successful fit (the prior stays out)."""

    # -- input -------------------------------------------------------------------------------
    def add_frame(self, rgb: np.ndarray, static: np.ndarray, prior_depth: np.ndarray | None = None) -> None:
        """rgb: [H, W, 3] uint8; static: [H, W] float static weight S in [0, 1]; prior_depth: [H, W] metres (a
        relative prior: relative inverse depth), 0 unknown."""
        assert rgb.shape[:2] == self.frame_hw and static.shape == self.frame_hw, (
            f"frame {self.frame_count}: rgb {rgb.shape} / static {static.shape} do not match {self.frame_hw}"
        )
        assert prior_depth is not None or not self.relative_prior, f"frame {self.frame_count}: a relative prior needs every frame's"
        static_grid = np.maximum(pool_to_cells(static, self.config.grid_stride), self.config.static_floor)
        frame = _Frame(self.frame_count, to_gray(rgb), static_grid, self._prior_grid(prior_depth))
        self.frame_count += 1
        if static_grid.mean() < 0.02:
            self._warn(f"frame {frame.index}: almost every pixel is masked as moving; its pose leans on its neighbours")
        if not self.keyframes:
            self._add_keyframe(frame, torch.eye(4, dtype=DTYPE, device=self.device))
            return
        last = len(self.keyframes) - 1
        forward, backward = self.correspondences(self.keyframes[last].gray, frame.gray)
        target, weight = self._edge(self.keyframes[last], frame, forward)
        frame.links.append((last, target, weight))
        displacement = np.linalg.norm(target - self.grid.reshape(-1, 2), axis=1)
        mean_flow = float((displacement * weight).sum() / max(weight.sum(), 1e-9))
        since = frame.index - self.keyframes[last].index
        if mean_flow > self.config.motion_threshold or since >= self.config.keyframe_every:
            self._promote(frame, forward, backward)
        else:
            self.pending.append(frame)

    def _prior_grid(self, prior_depth: np.ndarray | None) -> np.ndarray | None:
        if prior_depth is None:
            return None
        assert prior_depth.shape == self.frame_hw, f"prior depth {prior_depth.shape} does not match {self.frame_hw}"
        stride = self.config.grid_stride
        rows, cols = self.grid_hw
        cells = prior_depth[: rows * stride, : cols * stride].reshape(rows, stride, cols, stride).transpose(0, 2, 1, 3).reshape(rows, cols, -1)
        # The median of a cell's known depths: robust to depth edges and holes.
        known = np.where(cells > 0, cells, np.nan)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # cells without a known value: NaN, dropped below
            median = np.nanmedian(known, axis=2)
            inverse = median if self.relative_prior else 1.0 / median
        return np.where(np.isfinite(median) & (median > 0), inverse, 0.0).astype(np.float32)

    def _edge(self, source: _Frame, target_frame: _Frame, corr: Correspondences) -> tuple[np.ndarray, np.ndarray]:
        """Target pixels [P, 2] and weights [P] = confidence x S_i(p) x S_j(target)."""
        target = corr.target.reshape(-1, 2)
        stride = self.config.grid_stride
        rows, cols = self.grid_hw
        col = np.clip((target[:, 0] // stride).astype(int), 0, cols - 1)
        row = np.clip((target[:, 1] // stride).astype(int), 0, rows - 1)
        weight = corr.confidence.reshape(-1) * source.static.reshape(-1) * target_frame.static[row, col]
        return target.astype(np.float32), weight.astype(np.float32)

    # -- keyframes ---------------------------------------------------------------------------
    def _add_keyframe(self, frame: _Frame, pose: torch.Tensor) -> None:
        if self.keyframes:
            start = float(self.inverse_depth[-1].median())
        else:
            start = 1.0
        depth = torch.full((1, len(self.rays)), start, dtype=DTYPE, device=self.device)
        if self.relative_prior:  # not fitted yet: the depth starts as without a prior
            self.prior_affine = torch.cat([self.prior_affine, torch.full((1, 2), torch.nan, dtype=DTYPE, device=self.device)])
        self.keyframes.append(frame)
        if frame.prior is not None and self.metric_prior:
            prior = torch.as_tensor(frame.prior.reshape(1, -1), dtype=DTYPE, device=self.device)
            depth = torch.where(prior > 0, prior, depth)
        frame.links = []
        self.poses = torch.cat([self.poses, pose[None]])
        self.inverse_depth = torch.cat([self.inverse_depth, depth])

    def _prior_inverse_depth(self, number: int) -> np.ndarray:
        """The prior inverse depth [P] of keyframe ``number`` (a relative one through its scale and shift; all unknown
        before its first fit), 0 unknown."""
        prior = self.keyframes[number].prior.reshape(-1).astype(np.float64)
        if not self.relative_prior:
            return prior
        scale, shift = self.prior_affine[number].tolist()
        with np.errstate(invalid="ignore"):  # NaN before the first fit: nothing is known
            aligned = scale * prior + shift
            return np.where((prior > 0) & (aligned > 0), aligned, 0.0)

    def _fit_prior_affine(self, active: list[int], depth: torch.Tensor, observed: torch.Tensor, first_fits: bool) -> None:
        """Refit (scale, shift) of the active keyframes' relative priors against their current inverse depth
        ``depth`` [A, P], on static pixels seen by an edge (``observed`` [A, P] bool): only those fitted before
        unless ``first_fits``. A keyframe whose fit is not trusted keeps its previous values."""
        relative = torch.as_tensor(np.stack([self.keyframes[n].prior.reshape(-1) for n in active]), dtype=DTYPE, device=self.device)
        static = torch.as_tensor(np.stack([self.keyframes[n].static.reshape(-1) for n in active]), dtype=DTYPE, device=self.device)
        scale, shift, ok = fit_scale_shift(relative, depth, static * observed * (relative > 0))
        rows = torch.tensor(active, device=self.device)
        current = self.prior_affine[rows]
        update = ok if first_fits else ok & torch.isfinite(current[:, 0])
        self.prior_affine[rows] = torch.where(update[:, None], torch.stack([scale, shift], 1), current)

    def _promote(self, frame: _Frame, forward: Correspondences, backward: Correspondences) -> None:
        last = len(self.keyframes) - 1
        guess = self._pose_guess(frame)
        self._add_keyframe(frame, guess)
        new = last + 1
        self._link(last, new, forward, backward)
        for older in range(last - 1, max(-1, new - 1 - self.config.temporal_radius), -1):
            self._link(older, new, *self.correspondences(self.keyframes[older].gray, frame.gray))
        # Non-keyframes since the last keyframe now have their second keyframe.
        for other in self.pending:
            corr, _ = self.correspondences(frame.gray, other.gray)
            other.links.append((new, *self._edge(frame, other, corr)))
            other.gray = None  # no longer needed: keeps memory bounded by the window
            self.others.append(other)
        self.pending = []
        if not self.initialised:
            if len(self.keyframes) >= self.config.warmup_keyframes:
                self._optimise(list(range(len(self.keyframes))), self.config.warmup_iterations, "warmup")
                self.initialised = True
            return
        active = list(range(max(0, len(self.keyframes) - self.config.window), len(self.keyframes)))
        self._optimise(active, self.config.frontend_iterations, "frontend")

    def _link(self, i: int, j: int, forward: Correspondences, backward: Correspondences) -> None:
        self.edges[(i, j)] = self._edge(self.keyframes[i], self.keyframes[j], forward)
        self.edges[(j, i)] = self._edge(self.keyframes[j], self.keyframes[i], backward)

    def _pose_guess(self, frame: _Frame) -> torch.Tensor:
        """Constant velocity from the last two keyframes, then motion-only against the last keyframe."""
        last = len(self.keyframes) - 1
        pose = self.poses[last].clone()
        if last >= 1:
            previous, current = self.keyframes[last - 1], self.keyframes[last]
            velocity = se3_log(torch.linalg.inv(self.poses[last - 1]) @ self.poses[last])
            ratio = (frame.index - current.index) / max(current.index - previous.index, 1)
            pose = pose @ se3_exp(velocity * ratio)
        return self._refine(pose, frame.links)

    def _refine(self, pose: torch.Tensor, links: list[tuple[int, np.ndarray, np.ndarray]]) -> torch.Tensor:
        """Motion-only Gauss-Newton of one pose against fixed keyframes (their poses and depths)."""
        if not links:
            return pose
        numbers = [number for number, _, _ in links]
        targets = torch.as_tensor(np.stack([t for _, t, _ in links]), dtype=DTYPE, device=self.device)
        weights = torch.as_tensor(np.stack([w for _, _, w in links]), dtype=DTYPE, device=self.device)
        start = pose
        for _ in range(self.config.refine_iterations):
            updated, weight_sum = motion_only_step(
                pose, self.poses[numbers], self.inverse_depth[numbers], self.rays, self.intrinsics, targets, weights,
                self.config.huber, self.config.min_depth,
            )
            if not bool(torch.isfinite(updated).all()):
                return start
            pose = updated
        return pose

    # -- optimisation ------------------------------------------------------------------------
    def _graph(self, active: list[int]) -> tuple[Graph, dict[int, int]]:
        local = {number: k for k, number in enumerate(active)}
        pairs = [(i, j) for (i, j) in self.edges if i in local and j in local]
        if not pairs:
            empty = torch.zeros(0, dtype=torch.long, device=self.device)
            return Graph(empty, empty, torch.zeros(0, len(self.rays), 2, dtype=DTYPE), torch.zeros(0, len(self.rays), dtype=DTYPE)), local
        graph = Graph(
            source=torch.tensor([local[i] for i, _ in pairs], device=self.device),
            target_frame=torch.tensor([local[j] for _, j in pairs], device=self.device),
            target=torch.as_tensor(np.stack([self.edges[p][0] for p in pairs]), dtype=DTYPE, device=self.device),
            weight=torch.as_tensor(np.stack([self.edges[p][1] for p in pairs]), dtype=DTYPE, device=self.device),
        )
        return graph, local

    def _optimise(self, active: list[int], iterations: int, phase: str) -> None:
        cfg = self.config
        graph, local = self._graph(active)
        if graph.source.numel() == 0:
            return
        backend = phase == "backend"
        damping = Damping(cfg.backend_damping, cfg.backend_epsilon) if backend else Damping(cfg.frontend_damping, cfg.frontend_epsilon)
        includes_first = active[0] == 0
        fixed = torch.zeros(len(active), dtype=torch.bool, device=self.device)
        if includes_first:
            fixed[0] = True
        else:
            fixed[: cfg.fixed_in_window] = True
        # Without a metric prior, only the first keyframe is fixed while it is active: scale is then a free gauge.
        renormalise = includes_first and not self.metric_prior
        # A keyframe's relative prior enters the cost once its scale and shift were fitted to the depth of its first
        # optimisation, which runs without it (with lambda_d the prior dominates: fitted to the initial guess, it
        # would pin the depth there). From then on they are refitted after every accepted step: alternating with
        # the Gauss-Newton steps, this descends the joint cost over depth, scale and shift.
        observed = None
        if self.relative_prior:  # grid pixels some edge of the window sees: only they carry tracked depth
            observed = torch.zeros(len(active), len(self.rays), dtype=DTYPE, device=self.device).index_add_(
                0, graph.source, graph.weight) > 0
        prior = self._depth_prior(active)
        smooth_pairs = torch.tensor([(k - 1, k) for k in range(1, len(active))], dtype=torch.long, device=self.device).reshape(-1, 2)
        poses, depth = self.poses[active], self.inverse_depth[active]
        args = dict(huber=cfg.huber, min_depth=cfg.min_depth, prior=prior, smooth_pairs=smooth_pairs, lambda_smooth=cfg.lambda_smooth)
        cost = total_cost(poses, depth, self.rays, self.intrinsics, graph, **args)
        lm = damping.lm
        for iteration in range(iterations):
            started = time.perf_counter()
            step = gauss_newton_step(poses, depth, self.rays, self.intrinsics, graph, fixed, damping=Damping(lm, damping.epsilon, damping.depth), **args)
            new_poses, new_depth = apply_update(poses, depth, step)
            if renormalise:
                new_poses, new_depth = normalise_scale(new_poses, new_depth, 0, step.depth_information > 0)
            new_cost = total_cost(new_poses, new_depth, self.rays, self.intrinsics, graph, **args)
            accepted = np.isfinite(new_cost) and new_cost <= cost * (1 + 1e-9)
            if accepted:
                poses, depth, cost = new_poses, new_depth, new_cost
                lm = max(lm / 3.0, 1e-9)
                if self.relative_prior:
                    self._fit_prior_affine(active, depth, observed, first_fits=False)
                    args["prior"] = self._depth_prior(active)
                    cost = total_cost(poses, depth, self.rays, self.intrinsics, graph, **args)
            else:
                lm = lm * 10.0
            self.log.append({
                "phase": phase, "keyframes": len(self.keyframes), "window": len(active), "iteration": iteration,
                "cost": cost, "accepted": bool(accepted), "active_edges": step.active_edges,
                "seconds": time.perf_counter() - started,
            })
        self.poses[active], self.inverse_depth[active] = poses, depth
        if self.relative_prior:
            self._fit_prior_affine(active, depth, observed, first_fits=True)

    def _depth_prior(self, active: list[int]) -> DepthPrior | None:
        if not self.has_prior:
            return None
        values, weights = [], []
        for number in active:
            frame = self.keyframes[number]
            if frame.prior is None:
                values.append(np.zeros(len(self.rays), np.float32))
                weights.append(np.zeros(len(self.rays), np.float32))
            else:
                prior = self._prior_inverse_depth(number)
                values.append(prior)
                weights.append(self.config.lambda_depth * frame.static.reshape(-1) * (prior > 0))
        return DepthPrior(*(torch.as_tensor(np.stack(rows), dtype=DTYPE, device=self.device) for rows in (values, weights)))

    def _add_proximity_edges(self) -> int:
        """Backend edges from each keyframe to older, non-adjacent keyframes that still overlap.

        The overlap test is DROID's: the mean flow the current poses and depths induce between the two
        keyframes; candidates are taken nearest first, never two adjacent ones (non-maximum suppression).
        """
        cfg = self.config
        count = len(self.keyframes)
        added = 0
        for i in range(count):
            candidates = [j for j in range(0, i - cfg.temporal_radius)]
            if not candidates or cfg.proximity_edges == 0:
                continue
            flows = self._induced_flow(i, candidates)
            chosen: list[int] = []
            for order in np.argsort(flows):
                j = candidates[order]
                if flows[order] > cfg.proximity_max_flow or len(chosen) >= cfg.proximity_edges:
                    break
                if any(abs(j - c) <= 1 for c in chosen) or (i, j) in self.edges:
                    continue
                chosen.append(j)
                self._link(j, i, *self.correspondences(self.keyframes[j].gray, self.keyframes[i].gray))
                added += 2
        return added

    def _induced_flow(self, i: int, candidates: list[int]) -> np.ndarray:
        """Mean |pixel motion| [len(candidates)] from keyframe i to each candidate (inf when mostly out of view)."""
        count = len(candidates)
        graph = Graph(
            source=torch.full((count,), i, dtype=torch.long, device=self.device),
            target_frame=torch.tensor(candidates, device=self.device),
            target=torch.zeros(count, len(self.rays), 2, dtype=DTYPE, device=self.device),
            weight=torch.ones(count, len(self.rays), dtype=DTYPE, device=self.device),
        )
        lin = reproject(self.poses, self.inverse_depth, self.rays, self.intrinsics, graph, self.config.min_depth, jacobians=False)
        height, width = self.frame_hw
        uv = lin.residual  # target is zero, so this is the projected pixel
        inside = lin.valid & (uv[..., 0] >= 0) & (uv[..., 0] <= width - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= height - 1)
        grid = torch.as_tensor(self.grid.reshape(-1, 2), dtype=DTYPE, device=self.device)
        motion = (uv - grid).norm(dim=-1)
        mean = (motion * inside).sum(1) / inside.sum(1).clamp_min(1)
        return torch.where(inside.float().mean(1) > 0.5, mean, torch.full_like(mean, float("inf"))).cpu().numpy()

    # -- output ------------------------------------------------------------------------------
    def finish(self) -> TrackingResult:
        cfg = self.config
        if self.pending and self.frame_count >= 3:
            # The last frame becomes a keyframe, so trailing frames (or a short sequence) are bracketed and optimised;
            # two frames alone stay motion-only (a two-view adjustment over a tiny baseline trades rotation for depth).
            frame = self.pending.pop()
            last = self.keyframes[-1]
            self._promote(frame, *self.correspondences(last.gray, frame.gray))
        if len(self.keyframes) >= 2:
            if not self.initialised:
                self._optimise(list(range(len(self.keyframes))), cfg.warmup_iterations, "warmup")
                self.initialised = True
            self._add_proximity_edges()
            self._optimise(list(range(len(self.keyframes))), cfg.backend_iterations, "backend")
        if self.frame_count <= 2 or len(self.keyframes) < 2:
            self._warn(f"only {self.frame_count} frame(s) with {len(self.keyframes)} keyframe(s): too few for a reliable "
                       "trajectory (monocular depth needs parallax over several frames)")
        if len(self.keyframes) >= 2 and float(self.poses[:, :3, 3].norm(dim=1).max()) < 1e-6:
            self._warn("the camera barely moved: depth is unobservable and poses stay at their start")
        poses = np.zeros((self.frame_count, 4, 4))
        for number, frame in enumerate(self.keyframes):
            poses[frame.index] = self.poses[number].cpu().numpy()
        for frame in self.others + self.pending:
            poses[frame.index] = self._non_keyframe_pose(frame).cpu().numpy()
        if not np.isfinite(poses).all():
            raise FloatingPointError("tracking produced a non-finite pose; this is a bug, please report the sequence")
        confidence, residual = self._keyframe_quality()
        rows, cols = self.grid_hw
        return TrackingResult(
            poses=poses,
            keyframe_frames=np.array([f.index for f in self.keyframes], np.int64),
            keyframe_inverse_depth=self.inverse_depth.reshape(-1, rows, cols).cpu().numpy().astype(np.float32),
            keyframe_confidence=confidence.reshape(-1, rows, cols).astype(np.float32),
            keyframe_residual=residual,
            grid_pixels=self.grid,
            log=self.log,
            warnings=self.warnings,
            metric_scale=self.metric_prior,
            prior_affine=self.prior_affine.cpu().numpy() if self.relative_prior else None,
        )

    def _non_keyframe_pose(self, frame: _Frame) -> torch.Tensor:
        """SE(3) interpolation between the frame's keyframes, then motion-only refinement against them."""
        numbers = [number for number, _, _ in frame.links]
        first = self.poses[numbers[0]]
        if len(numbers) == 2:
            a, b = self.keyframes[numbers[0]].index, self.keyframes[numbers[1]].index
            fraction = (frame.index - a) / max(b - a, 1)
            pose = first @ se3_exp(fraction * se3_log(torch.linalg.inv(first) @ self.poses[numbers[1]]))
        else:
            pose = first.clone()
        return self._refine(pose, frame.links)

    def _keyframe_quality(self) -> tuple[np.ndarray, np.ndarray]:
        """Per keyframe: the sum of final weights on each grid pixel and the weighted mean residual (px)."""
        count = len(self.keyframes)
        confidence = np.zeros((count, len(self.rays)))
        residual = np.full(count, np.nan)
        graph, _ = self._graph(list(range(count)))
        if graph.source.numel() == 0:
            return confidence, residual
        lin = reproject(self.poses, self.inverse_depth, self.rays, self.intrinsics, graph, self.config.min_depth, jacobians=False)
        weight = robust_weights(lin, graph, self.config.huber)
        norm = lin.residual.norm(dim=-1)
        conf = torch.zeros(count, len(self.rays), dtype=DTYPE, device=self.device).index_add_(0, graph.source, weight)
        weighted = torch.zeros(count, dtype=DTYPE, device=self.device).index_add_(0, graph.source, (weight * norm).sum(1))
        total = torch.zeros(count, dtype=DTYPE, device=self.device).index_add_(0, graph.source, weight.sum(1))
        residual = torch.where(total > 0, weighted / total.clamp_min(1e-12), torch.full_like(total, float("nan")))
        return conf.cpu().numpy(), residual.cpu().numpy()

    def _warn(self, message: str) -> None:
        log.warning(message)
        self.warnings.append(message)


def track_sequence(
    config: TrackingConfig,
    frames,  # iterable of [H, W, 3] uint8
    statics,  # iterable of [H, W] float32 static weights
    intrinsics: np.ndarray,  # [3, 3]
    frame_hw: tuple[int, int],
    priors=None,  # iterable of [H, W] metres (relative_prior: relative inverse depth) or None
    correspondences: CorrespondenceSource | None = None,
    relative_prior: bool = False,
) -> TrackingResult:
    """Track a whole sequence: the streaming loop around ``Tracker``."""
    tracker = Tracker(config, intrinsics, frame_hw, correspondences, relative_prior)
    priors = priors if priors is not None else iter(lambda: None, 0)
    for rgb, static, prior in zip(frames, statics, priors):
        tracker.add_frame(rgb, static, prior)
    return tracker.finish()
