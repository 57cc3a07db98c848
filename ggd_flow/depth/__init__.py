"""Monocular depth priors: Depth Anything V2 (``depth_anything``) on the project's DINOv2 encoder, its
settings (``config``, light: no torch), its checkpoints (``weights``) and the per-frame scale and shift
that align a relative prior with the tracked inverse depth (``alignment``). See docs/depth.md."""
