# ggd-flow catalog: sequences, datasets (artifact locations) and stage parameters.
#
# * `sequences:` name -> source. Add your own with a few lines (see README, "Your own sequence").
#   An extra file given with `--catalog extra.yaml` is merged over this one; its `sequences:`
#   replaces this list unless that file says `extend: true`.
# * `datasets:` every artifact a stage reads or writes. `{seq}` is the sequence name; relative
#   filepaths are under the data directory (`data/`, or `--data-dir DIR`).
# * `params:` every stage parameter, with the paper's values as defaults. `${a.b}` refers to
#   another parameter. Override with `--params a.b=value`, or per sequence under its `params:`.

sequences:
  toy_walker:
    source: toy
    seed: 1
    frames: 120
    size: [240, 320]
    movers: 1
  toy_crowd:
    source: toy
    seed: 2
    frames: 120
    size: [240, 320]
    movers: 5
    speed: 1.5

datasets:
  frames:        {type: zarr,           filepath: "02_frames/{seq}/frames.zarr"}
  frames_index:  {type: parquet,        filepath: "02_frames/{seq}/frames.parquet"}
  gt_poses:      {type: parquet,        filepath: "02_frames/{seq}/gt_poses.parquet"}
  gt_depth:      {type: zarr,           filepath: "02_frames/{seq}/gt_depth.zarr"}
  gt_masks:      {type: zarr,           filepath: "02_frames/{seq}/gt_masks.zarr"}
  features:      {type: zarr,           filepath: "03_features/{seq}.zarr"}
  flow:          {type: zarr,           filepath: "03_flow/{seq}.zarr"}
  depth:         {type: zarr,           filepath: "03_depth/{seq}.zarr"}   # on demand: Depth Anything V2 per frame (docs/depth.md)
  gmm_model:     {type: torch,          filepath: "models/gmm/${features.backbone}.pt"}
  masks:         {type: zarr,           filepath: "04_masks/{seq}.zarr"}
  mask_metrics:  {type: parquet,        filepath: "07_eval/masks/{seq}.parquet"}
  trajectory:    {type: tum_trajectory, filepath: "05_tracking/{seq}/trajectory.txt"}
  keyframes:     {type: parquet,        filepath: "05_tracking/{seq}/keyframes.parquet"}
  keyframe_depth: {type: zarr,          filepath: "05_tracking/{seq}/keyframe_depth.zarr"}
  tracking_log:  {type: parquet,        filepath: "05_tracking/{seq}/optimisation_log.parquet"}
  gaussians:     {type: ply,            filepath: "06_map/{seq}/point_cloud.ply"}
  renders:       {type: zarr,           filepath: "06_map/{seq}/renders.zarr"}
  uncertainty:   {type: zarr,           filepath: "06_map/{seq}/uncertainty.zarr"}
  mapping_log:   {type: parquet,        filepath: "06_map/{seq}/mapping_log.parquet"}
  metrics:       {type: parquet,        filepath: "07_eval/{seq}.parquet"}
  render_metrics: {type: parquet,       filepath: "07_eval/render/{seq}.parquet"}
  report:        {type: json,           filepath: "08_reporting/summary.json"}  # the report's tables as numbers, what ran
  report_html:   {type: text,           filepath: "08_reporting/report.html"}   # the report (docs/report.md): open in a browser
  report_md:     {type: text,           filepath: "08_reporting/report.md"}     # the same as Markdown
  report_files:  {type: image_folder,   filepath: "08_reporting/report_files"}  # their pictures, 3D scenes and three.js licence

params:
  ingest:
    resolution: 320          # long side in pixels after resizing, never enlarging (the paper uses 384x512: set 512), or [H, W], or null (original)
    assoc_max_dt: 0.02       # seconds; TUM associate.py's default tolerance for rgb/depth/gt matching
    skip_bad_frames: false   # true: drop unreadable frames and record them in the manifest
  features:
    backbone: alike-n        # alike-n (shipped, offline) | dinov2_vits14 | dinov2_vits14_reg | dinov2_vitb14 | dinov2_vitl14 ...
    weights: null            # path to the backbone's .pth (null: shipped alike-n, or DINOv2's file in $TORCH_HOME/hub/checkpoints)
    patch_size: 14           # stride of the patch grid in resized-image pixels
    batch_size: null         # frames per forward pass (null: 8 for ALIKE; for DINOv2 by input size and width, ViT-S/14 at 240x320: 16)
    threads: 0               # torch threads (0: one per core given to this worker)
    precision: fp32          # fp32 | bf16-autocast | bf16 (whole network in bfloat16); see docs/features.md for speed and accuracy
    device: cpu              # cpu | cuda
    compile: false           # torch.compile the network (needs a C++ compiler; one-off compile; faster, see docs/features.md)
  depth:                     # monocular depth prior, Depth Anything V2 (on demand: tracking.depth_prior: network; docs/depth.md)
    encoder: vits            # vits (Apache-2.0 weights) | vitb | vitl (CC-BY-NC-4.0 weights)
    head: relative           # relative (inverse depth up to scale and shift) | metric_hypersim (indoor, 20 m) | metric_vkitti (outdoor, 80 m)
    weights: null            # path to the official .pth (null: its official name in $TORCH_HOME/hub/checkpoints); never downloaded
    max_depth: null          # metric heads: metres at full scale (null: the checkpoint's, 20 / 80)
    input_size: null         # shorter side at the network's input (official demo: 518); null: the frames' shorter side, rounded down to x14
    precision: fp32          # fp32 | bf16 (whole network in bfloat16; speed and accuracy in docs/depth.md)
    batch_size: 4            # frames per forward pass
    device: cpu              # cpu | cuda
    threads: 0               # torch threads (0: one per core given to this worker)
  flow:
    dis_preset: medium       # OpenCV DIS preset: ultrafast | fast | medium (see docs/motion_cue.md for speed/J)
    # The shipped motion model runs best on this finer flow but was trained on the preset's (all three null):
    # catalogs/shipped_training_flow.yaml reproduces it; gmm_train on this flow scored lower (docs/gmm.md).
    dis_finest_scale: 0      # finest pyramid level DIS refines on (0: full resolution); null keeps the preset's (medium: 1)
    dis_patch_size: 6        # DIS patch side (pixels); null keeps the preset's (medium: 12)
    dis_patch_stride: 3      # DIS patch stride (pixels); null keeps the preset's (medium: 8)
    ego_motion: homography   # global motion removed from the flow: homography | fundamental | plane_parallax | none
    sample_step: 8           # stride (pixels) of the grid of flow correspondences the ego-motion is fitted to
    ransac_threshold: 1.0    # RANSAC inlier threshold in pixels
    seed: 0                  # OpenCV RNG seed set before each RANSAC fit (deterministic results)
    patch_size: ${features.patch_size}  # the cue is pooled onto the features' patch grid
  gmm:                       # motion model and its training (docs/gmm.md); catalogs/davis.yaml sets the DAVIS split
    train_sequences: [toy_walker]  # sequences trained on (toy ones count as synthetic)
    val_sequences: [toy_crowd]     # early stopping on their J; never trained on
    use_cue: true            # true: ego-motion residual cue (2 ch/patch) as extra input; false: the paper's features-only model
    queue_length: 12         # L: feature maps in the FIFO queue
    queue_stride: 1          # s: frames between queued frames (queue = t-1, t-1-s, ..., t-1-s(L-1))
    model_dim: 64            # width of tokens / queries / keys / values
    heads: 4                 # attention heads
    use_enhancer: true       # dynamic/static heads: F_enh = F_attn (1 + alpha D)(1 - alpha S)
    positional_encoding: true  # 2-D sine/cosine patch positions on queries and keys
    slot_encoding: true      # learned key/value offset per queue slot (frame age)
    spatial_kernel: 3        # residual depthwise conv over the patch grid before the head (0: none)
    ffn_layers: 2            # hidden layers of the per-patch head
    ffn_hidden: 64           # their width
    dropout: 0.1             # token and head dropout while training
    mask_feedback: true      # feed the previous frame's predicted probability back in (memory for movers that stop; docs/gmm.md)
    lambda_l1: 1.0           # lambda_1: L1 on probabilities
    lambda_bce: 1.0          # lambda_2: binary entropy
    lambda_dice: 1.0         # lambda_3: soft Dice
    lr: 0.0003               # AdamW learning rate, cosine decay to 5 % (3e-4 measured better than 1e-3, docs/gmm.md)
    weight_decay: 0.05       # AdamW weight decay
    steps: 1000              # maximum optimiser steps
    batch_size: 8            # clips of L+1 frames per step
    eval_every: 100          # steps between validation passes (early stopping, resumable checkpoint)
    patience: 4              # validation passes without improvement before stopping
    max_minutes: 0           # wall-clock cap (0: none); the best model so far is kept
    seed: 0                  # seed of every random choice (deterministic training)
    feature_dropout: 0.1     # augmentation: probability of zeroing a feature channel of a clip
    feature_noise: 0.02      # augmentation: Gaussian noise on features
    cue_noise: 0.1           # augmentation: Gaussian noise on the cue (cue units)
    flip_prob: 0.5           # augmentation: horizontal flip (cue x negated)
    max_stride: 2            # augmentation: queue frames every k*queue_stride frames, k in 1..max_stride
    toy_fraction: 0.4        # fraction of batches drawn from toy sequences
    prior_drop: 0.2          # mask feedback: probability of an all-zero previous-frame probability in training
    prior_noise: 0.15        # mask feedback: noise on it
    prior_clutter: 0.3       # mask feedback: probability of a shift, a false and an erased rectangle in it
    feedback_steps: 5        # mask feedback: frames each clip runs through in order, the model's own output fed forward
    val_dilation_radius: ${masks.dilation_radius}  # dilation used when scoring validation masks
    refine: true             # then train the pixel refiner (frame RGB + dense residual sharpen the patch logits; docs/gmm.md)
    refiner:                 # its architecture (ggd_flow.motion.refine.RefinerConfig)
      width: 8               # hidden channels (16 measured 0.004 J better, within the seed spread, and 1.5x slower; docs/gmm.md "Speed")
      dilations: [1, 2, 4, 8]  # one residual 3x3 conv per entry (receptive field 33 px)
      use_rgb: true          # image edges as input
      use_residual: true     # the flow stage's dense ego-motion residual as input
      use_previous: false    # memory input: its own probability of frame t-1 moved by the flow (measured no better)
    refiner_training:        # its optimisation, the GMM frozen (ggd_flow.motion.refine.RefinerTrainConfig)
      steps: 4000            # maximum optimiser steps
      batch_size: 8          # crops per step
      crop: 128              # square full-resolution training crops (pixels)
      lr: 0.001              # AdamW learning rate, cosine decay to 5 %
      eval_every: 500        # steps between validation passes (early stopping)
      patience: 3            # validation passes without improvement before stopping
      select_on: JF          # validation score the refiner is early-stopped and kept on: J | JF (mean of J and boundary F; J kept one with 0.04 lower F)
      logit_noise: 0.0       # Gaussian noise on the GMM's patch logits of a crop (its training-set outputs are too good)
      logit_scale: 0.0       # patch logits of a crop scaled by exp(u), u uniform in +-logit_scale
      toy_fraction: ${gmm.toy_fraction}  # fraction of crops from toy sequences
      unroll: 4              # memory input: consecutive frames per crop, each fed the refiner's own previous output
      seed: ${gmm.seed}      # seed of initialisation and crops
  masks:
    model: shipped           # shipped (ggd_flow/motion/weights/gmm_<backbone>.pt) | trained (data/models/gmm/<backbone>.pt, runs gmm_train)
    dilation_radius: 1       # disk radius (pixels) for dilating the Otsu mask (2 until 2026-12-24; docs/gmm.md, "The dilation radius")
    queue_padding: first     # the GMM's queue before frame 0: first (frame 0, then with frame 1's cue) | zeros (as trained; docs/gmm.md)
    refiner_reach: 7         # the refined mask stays within this many pixels of the GMM's own mask (null: unconstrained)
    refiner_regions: true    # keep each region of the refined mask that reaches into that support whole; false: only its pixels within the reach
  tracking:                  # masked dense bundle adjustment (ggd_flow.tracking.config.TrackingConfig, docs/tracking.md)
    masks: gmm               # dynamic mask M: gmm (masks stage) | gt (ground truth) | none
    static_weight: mask      # S from M: mask (S = 1 - M, the paper's) | prob (S = 1 - prob, soft; gmm only)
    static_floor: 0.0        # lowest static weight (0: masked pixels contribute nothing)
    depth_prior: none        # D_est: none | gt (the sequence's depth) | external (tracking.depth_prior_path) | network (the depth stage; relative: scale and shift fitted per keyframe)
    depth_prior_path: null   # external: a zarr [N, H, W] metres or a folder of TUM depth PNGs; {seq} is replaced
    lambda_depth: 1000.0     # lambda_d of the prior term lambda_d sum S (d - 1/D_est)^2 (inverse depth in 1/m against px^2; docs/tracking.md)
    lambda_smooth: 0.01      # lambda_s of the smoothness term ||log(T_{k-1}^-1 T_k)||^2
    grid_stride: 8           # pixels between depth samples (DROID's 1/8 grid: 40x30 at 320x240)
    flow_preset: medium      # DIS preset of the correspondences
    flow_finest_scale: 1     # DIS finest level (null: the preset's)
    consistency_sigma: 0.3   # forward-backward consistency scale (px): confidence 1 / (1 + (err/sigma)^2)
    huber: 1.5               # Huber threshold of the reprojection residual (px)
    motion_threshold: 5.0    # new keyframe when the mean static flow since the last one exceeds this (px at the frames' size)
    keyframe_every: 9        # a keyframe forced after this many frames (WildGS-SLAM: 9)
    warmup_keyframes: 5      # keyframes before the first joint optimisation (DROID: 8)
    warmup_iterations: 15    # its Gauss-Newton iterations
    window: 12               # frontend sliding window, keyframes (DROID: 25; 12 as accurate here, docs/tracking.md)
    fixed_in_window: 2       # oldest poses of a full window held fixed (gauge and scale)
    temporal_radius: 3       # links to this many previous keyframes, both ways (DROID: 2-3)
    frontend_iterations: 3   # Gauss-Newton iterations per new keyframe
    backend_iterations: 12   # final global optimisation over all keyframes
    proximity_edges: 3       # backend: extra edges per keyframe to older overlapping keyframes
    proximity_max_flow: 40.0 # backend: their mean induced flow must stay below this (px)
    frontend_damping: 1.0e-4 # lm, frontend (DROID 1e-4): reduced diagonal += ep + lm * diag
    frontend_epsilon: 0.1    # ep, frontend (DROID 0.1)
    backend_damping: 1.0e-5  # lm, backend (DROID 1e-5)
    backend_epsilon: 0.01    # ep, backend (DROID 1e-2)
    min_depth: 0.25          # points nearer than this (normalised scale) are dropped (DROID 0.25)
    refine_iterations: 5     # motion-only Gauss-Newton iterations per non-keyframe
    device: cpu              # cpu | cuda
    threads: 0               # torch threads of the solver (0: the worker's share of the cores; docs/tracking.md)
  mapping:                   # incremental 3D Gaussian map (ggd_flow.mapping.config.MappingConfig, docs/mapping.md)
    masks: ${tracking.masks} # dynamic mask M: gmm (masks stage) | gt (ground truth) | none
    depth: tracked           # D_est: tracked (the keyframe depth of track, upsampled) | prior (tracking.depth_prior's depth)
    uncertainty: true        # learn U (MLP on the patch features, GMM prior); false: U = 1 (ablation)
    adaptive_ssim: true      # SSIM windows count static pixels only; false: plain SSIM (ablation)
    knn_fill: true           # fill pixels under the dynamic mask from k static neighbours (static KD-tree); false: ablation
    init_opacity: 0.5        # opacity of a newly inserted Gaussian (the paper's)
    sample_stride: 4         # one Gaussian per stride x stride block of newly observed pixels (stratified random)
    scale_factor: 0.5        # initial sigma = scale_factor * sample_stride * depth / focal (half the sample spacing)
    new_alpha: 0.5           # a pixel is newly observed where the map's rendered alpha is below this
    knn_k: 10                # static neighbours each fill Gaussian draws its depth and colour from (the paper's)
    fill_scale: 1.5          # fill Gaussians are this much larger than inserted ones
    fill_opacity: 0.8        # and this opaque
    fill_placeholder: false  # true: fill Gaussians give way to the real surface once it is seen (docs/mapping.md)
    t_max: 0.1               # T_max of the uncertainty prior L_prior = sum M |1/U - T_max| (the paper's)
    lambda_d: 0.5            # weight of the depth term in L_3DGS (the paper's)
    lambda_photometric: 1.0  # lambda_1 of the mapping loss (L_3DGS)
    lambda_isotropic: 10.0   # lambda_2 of the mapping loss (L_iso; WildGS-SLAM's 10)
    lambda_ssim: 0.2         # lambda_3 of the mapping loss (L_ssim_dy; 3DGS's D-SSIM share)
    uncertainty_lambda_photometric: 1.0  # lambda_1 of L_uncer (L_3DGS, renders detached)
    uncertainty_lambda_prior: 1.0        # lambda_2 of L_uncer (L_prior)
    uncertainty_lambda_log: 0.1          # lambda_3 of L_uncer (log U): U = 1 at a residual of 0.05
    uncertainty_hidden: 32   # hidden width of the uncertainty MLP
    uncertainty_floor: 0.1   # U = floor + softplus(.), so 1/U^2 <= 100
    iterations_per_keyframe: 10  # optimisation steps after each keyframe (docs/mapping.md: PSNR per second)
    window: 8                # keyframes those steps draw their views from
    final_iterations: 100    # final refinement steps over all keyframes
    prune_opacity: 0.05      # Gaussians below this opacity are removed after each keyframe
    lr_means: 0.001          # Adam learning rates: means (x the median keyframe depth),
    lr_colors: 0.01          #   colours,
    lr_opacities: 0.05       #   opacity logits,
    lr_scales: 0.01          #   log scales,
    lr_quats: 0.002          #   quaternions,
    lr_exposure: 0.01        #   per-keyframe exposure (a, b): exp(a) I + b,
    lr_uncertainty: 0.001    #   the uncertainty MLP
    seed: 0                  # seed of sampling, view order and the MLP's initial weights
    device: cpu              # cpu | cuda (gsplat's rasteriser on CUDA when installed)
    threads: 0               # torch threads (0: one per core given to this worker)
  evaluate:
    align: sim3              # Umeyama alignment before ATE: sim3 (monocular: the scale is arbitrary) | se3 | none
    max_time_difference: 0.01  # seconds; evo's default for matching estimate and ground-truth timestamps
    lpips: alex              # LPIPS on static regions: alex | vgg | none; needs weights you bring (docs/mapping.md, "LPIPS")
    lpips_backbone: null     # torchvision's classifier .pth (null: $TORCH_HOME/hub/checkpoints/alexnet-owt-7be5be79.pth)
    lpips_heads: null        # lpips' v0.1 heads <net>.pth (null: from an installed `lpips` package)
  report:                    # the run report, 08_reporting/report.html and report.md (docs/report.md)
    strip_frames: 6          # frames shown per sequence in the mask, render and uncertainty strips (evenly spaced)
    viewer_points: 50000     # most Gaussian centres per sequence in the 3D view (a seeded random subset)
    ablation_dir: 07_eval/ablations  # folder under the data directory whose *.parquet ablation tables the report shows
