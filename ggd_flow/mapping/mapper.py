"""GGD-SLAM's incremental mapping on tensors: keyframes arrive one at a time (poses and depth fixed by tracking),
Gaussians are inserted for what is new, a few optimisation steps follow each keyframe, a final refinement
runs over all keyframes; then any frame can be rendered. Schedule and defaults: docs/mapping.md.

One optimisation step renders one keyframe view and takes two Adam steps:

* the map (and the view's exposure) on L_map = λ1·L_3DGS + λ2·L_iso + λ3·L_ssim_dy with U detached;
* the uncertainty MLP on L_uncer = λ1·L_3DGS + λ2·L_prior + λ3·log U with the render detached.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch
from torch import Tensor

from ggd_flow.geometry_torch import invert_se3, project, transform_points
from ggd_flow.mapping.config import MappingConfig
from ggd_flow.mapping.gaussians import GaussianMap, insertion_gaussians, knn_fill_gaussians
from ggd_flow.mapping.losses import isotropic_loss, mapping_loss, photometric_depth_loss, uncertainty_loss, uncertainty_prior_loss
from ggd_flow.mapping.rasterize import Render, render
from ggd_flow.mapping.ssim import adaptive_ssim_loss
from ggd_flow.mapping.uncertainty import UncertaintyMLP, patch_to_pixels
from ggd_flow.metrics.rendering import masked_psnr

LOG_COLUMNS = ("phase", "keyframes", "view_frame", "step", "loss", "l_3dgs", "l_ssim_dy", "psnr_static_db", "gaussians", "seconds")
"""One row of :attr:`Mapper.log` per optimisation step; ``seconds`` counts from the mapper's creation."""


@dataclass(frozen=True)
class KeyframeView:
    """What the mapper is given of one keyframe."""

    frame: int
    """Its index in the sequence."""
    rgb: Tensor  # [H, W, 3] float in [0, 1]
    dynamic: Tensor  # [H, W] bool: M, the dynamic mask (all False without masks)
    depth: Tensor  # [H, W] D_est, camera z in the trajectory's units; 0 = unknown
    features: Tensor  # [H', W', C] patch features (for the uncertainty MLP)
    camera_to_world: Tensor  # [4, 4]


class Mapper:
    """The map of one sequence, built keyframe by keyframe."""

    def __init__(
        self,
        config: MappingConfig,
        intrinsics: Tensor,  # [3, 3]
        size: tuple[int, int],  # (H, W) of the frames
        feature_channels: int,
    ):
        self.config = config
        self.device = torch.device(config.device)
        self.intrinsics = intrinsics.to(self.device, torch.float32)
        self.height, self.width = size
        self.generator = torch.Generator().manual_seed(config.seed)
        self.gaussians = GaussianMap.empty(torch.float32, self.device)
        self.is_fill = torch.zeros(0, dtype=torch.bool, device=self.device)  # [N] which Gaussians the occlusion fill made
        self.views: list[KeyframeView] = []
        self.exposures = torch.zeros((0, 2), device=self.device)  # [K, 2] (a, b): exp(a) I + b
        with torch.random.fork_rng(devices=[]):  # seeded initial weights, the caller's global RNG left as it was
            torch.manual_seed(config.seed)
            self.uncertainty_model = UncertaintyMLP(feature_channels, config.uncertainty_hidden, config.uncertainty_floor).to(self.device)
        self.uncertainty_optimizer = torch.optim.Adam(self.uncertainty_model.parameters(), lr=config.lr_uncertainty)
        self.scene_scale: float | None = None
        self.log: list[tuple] = []
        self.steps = 0
        self.started = time.perf_counter()
        self._optimizer: torch.optim.Optimizer | None = None

    # --- the map's tensors and their optimiser -------------------------------------------------------------

    def _set_gaussians(self, gaussians: GaussianMap) -> None:
        """Replace the map; a fresh Adam over its leaves and the exposures (moments restart, as after a
        densification in 3DGS, since the rows no longer match)."""
        for tensor in gaussians.tensors():
            tensor.requires_grad_(True)
        self.exposures = self.exposures.detach().requires_grad_(True)
        self.gaussians = gaussians
        config, scale = self.config, self.scene_scale or 1.0
        rates = {"means": config.lr_means * scale, "log_scales": config.lr_scales, "quats": config.lr_quats,
                 "opacity_logits": config.lr_opacities, "colors": config.lr_colors}
        groups = [{"params": [getattr(gaussians, name)], "lr": rates[name]} for name in GaussianMap.FIELDS]
        groups.append({"params": [self.exposures], "lr": config.lr_exposure})
        self._optimizer = torch.optim.Adam(groups, eps=1e-15)

    def _render(self, camera_to_world: Tensor, gaussians: GaussianMap | None = None) -> Render:
        gaussians = gaussians or self.gaussians
        return render(
            gaussians.means, gaussians.quats, gaussians.scales(), gaussians.opacities(), gaussians.colors,
            camera_to_world.to(self.device, torch.float32), self.intrinsics, self.width, self.height,
        )

    def _uncertainty(self, features: Tensor) -> Tensor:  # features [H', W', C] -> [1, 1, H, W]
        if not self.config.uncertainty:
            return torch.ones((1, 1, self.height, self.width), device=self.device)
        per_patch = self.uncertainty_model(features.to(self.device, torch.float32)[None])
        return patch_to_pixels(per_patch, (self.height, self.width))

    # --- keyframes --------------------------------------------------------------------------------------

    def add_keyframe(self, view: KeyframeView) -> None:
        """Insert Gaussians for what the map does not explain in ``view``, then optimise over the window."""
        assert view.rgb.shape == (self.height, self.width, 3), f"keyframe rgb is [H, W, 3] = {(self.height, self.width, 3)}, got {tuple(view.rgb.shape)}"
        assert view.dynamic.shape == view.depth.shape == (self.height, self.width), "keyframe dynamic and depth are [H, W]"
        view = KeyframeView(view.frame, view.rgb.to(self.device, torch.float32), view.dynamic.to(self.device),
                            view.depth.to(self.device, torch.float32), view.features.to(self.device), view.camera_to_world.to(self.device, torch.float32))
        if self.scene_scale is None:
            known = view.depth[torch.isfinite(view.depth) & (view.depth > 0)]
            self.scene_scale = float(known.median()) if known.numel() else 1.0
        self.views.append(view)
        self.exposures = torch.cat([self.exposures.detach(), torch.zeros((1, 2), device=self.device)])
        self._insert(view)
        config = self.config
        window = list(range(max(0, len(self.views) - config.window), len(self.views)))
        for step in range(config.iterations_per_keyframe):
            newest = step % 2 == 0 or len(window) == 1
            index = window[-1] if newest else window[int(torch.randint(len(window), (1,), generator=self.generator))]
            self._step(index, "keyframe")
        self._prune()

    def _insert(self, view: KeyframeView) -> None:
        """Gaussians for the newly observed pixels of ``view``, and the occlusion fill under its mask."""
        config = self.config
        placeholder = config.fill_placeholder
        explaining = self.gaussians.select(~self.is_fill) if placeholder else self.gaussians
        if len(explaining):
            with torch.no_grad():
                newly_observed = self._render(view.camera_to_world, explaining).alpha < config.new_alpha
        else:
            newly_observed = torch.ones_like(view.dynamic)
        common = {"stride": config.sample_stride, "scale_factor": config.scale_factor, "generator": self.generator}
        inserted, _ = insertion_gaussians(view.rgb, view.depth, ~view.dynamic, newly_observed, view.camera_to_world,
                                          self.intrinsics, opacity=config.init_opacity, **common)
        kept = ~(self.is_fill & self._centres_on(view, newly_observed & ~view.dynamic)) if placeholder else None
        gaussians, is_fill = (self.gaussians, self.is_fill) if kept is None else (self.gaussians.select(kept), self.is_fill[kept])
        new = inserted
        if config.knn_fill:
            new = new.concatenate(knn_fill_gaussians(view.rgb, view.depth, ~view.dynamic, newly_observed, view.camera_to_world,
                                                     self.intrinsics, k=config.knn_k, fill_scale=config.fill_scale,
                                                     opacity=config.fill_opacity, **common))
        fill_flags = torch.arange(len(new), device=self.device) >= len(inserted)
        self.is_fill = torch.cat([is_fill, fill_flags])
        self._set_gaussians(gaussians.concatenate(new))

    def _centres_on(self, view: KeyframeView, pixels: Tensor) -> Tensor:  # pixels [H, W] bool -> [N] bool
        """Which Gaussians' centres project, in front of the camera, onto one of ``pixels`` of ``view``."""
        with torch.no_grad():
            camera = transform_points(invert_se3(view.camera_to_world), self.gaussians.means)
            uv, z = project(camera, self.intrinsics)
            column, row = uv[:, 0].floor().long(), uv[:, 1].floor().long()
            inside = (z > 0) & (column >= 0) & (column < self.width) & (row >= 0) & (row < self.height)
            hit = torch.zeros(len(self.gaussians), dtype=torch.bool, device=self.device)
            hit[inside] = pixels[row[inside], column[inside]]
        return hit

    def refine(self, progress=None) -> None:
        """The final refinement: ``final_iterations`` steps on keyframes drawn uniformly from all of them."""
        steps = range(self.config.final_iterations)
        for _ in progress(steps) if progress else steps:
            self._step(int(torch.randint(len(self.views), (1,), generator=self.generator)), "final")
        self._prune()

    def _prune(self) -> None:
        with torch.no_grad():
            keep = self.gaussians.opacities() >= self.config.prune_opacity
            for tensor in self.gaussians.tensors():
                keep &= torch.isfinite(tensor).reshape(len(self.gaussians), -1).all(dim=1)
        if not bool(keep.all()):
            self.is_fill = self.is_fill[keep]
            self._set_gaussians(self.gaussians.select(keep))

    # --- one optimisation step --------------------------------------------------------------------------

    def _step(self, index: int, phase: str) -> None:
        config, view = self.config, self.views[index]
        rendered = self._render(view.camera_to_world)
        gain, offset = self.exposures[index, 0], self.exposures[index, 1]
        rgb_render = (gain.exp() * rendered.rgb + offset).permute(2, 0, 1)[None]  # [1, 3, H, W]
        rgb = view.rgb.permute(2, 0, 1)[None]
        depth_render, depth_est = rendered.depth[None, None], view.depth[None, None]
        dynamic = view.dynamic[None, None]
        uncertainty = self._uncertainty(view.features)  # [1, 1, H, W]

        l_3dgs = photometric_depth_loss(rgb_render, rgb, depth_render, depth_est, uncertainty.detach(), lambda_d=config.lambda_d)
        ssim_static = ~dynamic if config.adaptive_ssim else torch.ones_like(dynamic)
        l_ssim = adaptive_ssim_loss(rgb_render, rgb, ssim_static)
        loss = mapping_loss(l_3dgs, isotropic_loss(self.gaussians.scales()), l_ssim, lambda1=config.lambda_photometric,
                            lambda2=config.lambda_isotropic, lambda3=config.lambda_ssim)
        self._optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self._optimizer.step()
        with torch.no_grad():
            self.gaussians.colors.clamp_(0.0, 1.0)

        if config.uncertainty:
            l_3dgs_u = photometric_depth_loss(rgb_render.detach(), rgb, depth_render.detach(), depth_est, uncertainty,
                                              lambda_d=config.lambda_d)
            l_uncer = uncertainty_loss(l_3dgs_u, uncertainty_prior_loss(uncertainty, dynamic, config.t_max), uncertainty,
                                       lambda1=config.uncertainty_lambda_photometric, lambda2=config.uncertainty_lambda_prior,
                                       lambda3=config.uncertainty_lambda_log)
            self.uncertainty_optimizer.zero_grad(set_to_none=True)
            l_uncer.backward()
            self.uncertainty_optimizer.step()

        self.steps += 1
        quality = masked_psnr(rgb_render[0].detach().clamp(0, 1).permute(1, 2, 0), view.rgb, ~view.dynamic)
        self.log.append((phase, len(self.views), view.frame, self.steps, loss.item(), l_3dgs.item(), l_ssim.item(), quality,
                         len(self.gaussians), time.perf_counter() - self.started))

    # --- outputs ----------------------------------------------------------------------------------------

    def exposure_for(self, frame: int) -> Tensor:  # [2]
        """The exposure of the last keyframe at or before ``frame`` (the first keyframe's before it)."""
        frames = [view.frame for view in self.views]
        index = max([i for i, keyframe in enumerate(frames) if keyframe <= frame], default=0)
        return self.exposures[index].detach()

    @torch.no_grad()
    def render_frame(
        self,
        frame: int,
        camera_to_world: Tensor,  # [4, 4]
    ) -> tuple[Tensor, Tensor]:  # rgb [H, W, 3] in [0, 1], expected depth [H, W] (0 where nothing is drawn)
        """Render any frame from its pose with the exposure of its keyframe (:meth:`exposure_for`)."""
        out = self._render(camera_to_world)
        gain, offset = self.exposure_for(frame)
        rgb = (gain.exp() * out.rgb + offset).clamp(0.0, 1.0)
        depth = torch.where(out.alpha > 1e-3, out.depth / out.alpha.clamp_min(1e-3), torch.zeros_like(out.depth))
        return rgb, depth

    @torch.no_grad()
    def uncertainty_map(self, features: Tensor) -> Tensor:  # features [H', W', C] -> [H, W]
        """U at every pixel of a frame from its patch features (ones without the uncertainty model)."""
        return self._uncertainty(features)[0, 0]
