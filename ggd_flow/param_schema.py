"""What every parameter under the catalog's ``params:`` may be: its type and range or choices.

The engine checks the parameters of every step of a plan against this before the first step runs
(and for ``--dry-run``), through the pipeline's ``check_parameters`` hook, so a bad value stops the
run with one line naming the key, the value and what is allowed. Sections with a light typed
config (``ingest``, ``masks``, ``tracking``, ``mapping``, ``depth``) are checked by that config class itself, so their rules
are written once; the others are declared key by key here because their config classes import
torch or OpenCV, which planning must not. ``tests/test_param_schema.py`` fails for a catalog key
nobody declared.

To declare a parameter: add ``"section.key": <Allowed>`` to :data:`KEYS` (``whole_number(0)``,
``number(above=0)``, ``number(0, 1)``, ``FLAG``, ``one_of("a", "b")``, ``or_null(...)``,
``list_of(...)``, ``TEXT`` from :mod:`ggd_flow.config`), or, for a section whose typed config
validates every field and imports nothing heavy, one entry in :data:`SECTIONS`:
``"section": ConfigSection(TheConfig, TheConfig.from_params)``.
"""

from __future__ import annotations

from ggd_flow.config import FLAG, TEXT, ConfigSection, ParameterSchema, list_of, number, one_of, or_null, whole_number
from ggd_flow.depth.config import DepthConfig
from ggd_flow.io.spec import IngestConfig
from ggd_flow.mapping.config import MappingConfig
from ggd_flow.metrics.lpips_weights import NETS as LPIPS_NETS
from ggd_flow.metrics.trajectory import ALIGNMENTS
from ggd_flow.motion.masks import MasksConfig
from ggd_flow.tracking.config import FLOW_PRESETS, TrackingConfig

BACKBONES = ("alike-t", "alike-n", "alike-l", "dinov2_vits14", "dinov2_vits14_reg", "dinov2_vitb14", "dinov2_vitb14_reg",
             "dinov2_vitl14", "dinov2_vitl14_reg")
"""``ggd_flow.features.extract.BACKBONE_NAMES``, which imports torch (a test keeps the two equal)."""
PRECISIONS = ("fp32", "bf16-autocast", "bf16")
"""``ggd_flow.features.extract.PRECISIONS`` (same)."""
EGO_MOTION_MODELS = ("homography", "fundamental", "plane_parallax", "none")
"""``ggd_flow.motion.flow.EGO_MOTION_MODELS``, which imports OpenCV (same)."""
REFINER_SELECTION = ("J", "JF")
"""``ggd_flow.motion.training_config.REFINER_SELECTION``, which imports torch (same)."""
DEVICES = one_of("cpu", "cuda")
FRACTION = number(0, 1)
WEIGHT = number(0)
RATE = number(above=0)
COUNT = whole_number(1)
SEED = whole_number(0)

SECTIONS = {
    "ingest": ConfigSection(IngestConfig, IngestConfig.from_params),
    "masks": ConfigSection(MasksConfig, MasksConfig.from_params),
    "tracking": ConfigSection(TrackingConfig, TrackingConfig.from_params),
    "mapping": ConfigSection(MappingConfig, MappingConfig.from_params),
    "depth": ConfigSection(DepthConfig, DepthConfig.from_params),
}

KEYS = {
    "features.backbone": one_of(*BACKBONES),
    "features.weights": or_null(TEXT),
    "features.patch_size": COUNT,
    "features.batch_size": or_null(COUNT),
    "features.threads": whole_number(0),
    "features.precision": one_of(*PRECISIONS),
    "features.device": DEVICES,
    "features.compile": FLAG,
    "flow.dis_preset": one_of(*FLOW_PRESETS),
    "flow.dis_finest_scale": or_null(whole_number(0, 4)),
    "flow.dis_patch_size": or_null(whole_number(2)),
    "flow.dis_patch_stride": or_null(COUNT),
    "flow.ego_motion": one_of(*EGO_MOTION_MODELS),
    "flow.sample_step": COUNT,
    "flow.ransac_threshold": RATE,
    "flow.seed": SEED,
    "flow.patch_size": COUNT,
    "gmm.train_sequences": list_of(TEXT),
    "gmm.val_sequences": list_of(TEXT),
    "gmm.use_cue": FLAG,
    "gmm.queue_length": whole_number(0),
    "gmm.queue_stride": COUNT,
    "gmm.model_dim": COUNT,
    "gmm.heads": COUNT,
    "gmm.use_enhancer": FLAG,
    "gmm.positional_encoding": FLAG,
    "gmm.slot_encoding": FLAG,
    "gmm.spatial_kernel": whole_number(0),
    "gmm.ffn_layers": whole_number(0),
    "gmm.ffn_hidden": COUNT,
    "gmm.dropout": FRACTION,
    "gmm.mask_feedback": FLAG,
    "gmm.lambda_l1": WEIGHT,
    "gmm.lambda_bce": WEIGHT,
    "gmm.lambda_dice": WEIGHT,
    "gmm.lr": RATE,
    "gmm.weight_decay": WEIGHT,
    "gmm.steps": COUNT,
    "gmm.batch_size": COUNT,
    "gmm.eval_every": COUNT,
    "gmm.patience": whole_number(0),
    "gmm.max_minutes": WEIGHT,
    "gmm.seed": SEED,
    "gmm.feature_dropout": FRACTION,
    "gmm.feature_noise": WEIGHT,
    "gmm.cue_noise": WEIGHT,
    "gmm.flip_prob": FRACTION,
    "gmm.max_stride": COUNT,
    "gmm.toy_fraction": FRACTION,
    "gmm.prior_drop": FRACTION,
    "gmm.prior_noise": WEIGHT,
    "gmm.prior_clutter": FRACTION,
    "gmm.feedback_steps": COUNT,
    "gmm.val_dilation_radius": whole_number(0),
    "gmm.refine": FLAG,
    "gmm.refiner.width": COUNT,
    "gmm.refiner.dilations": list_of(COUNT),
    "gmm.refiner.use_rgb": FLAG,
    "gmm.refiner.use_residual": FLAG,
    "gmm.refiner.use_previous": FLAG,
    "gmm.refiner_training.steps": COUNT,
    "gmm.refiner_training.batch_size": COUNT,
    "gmm.refiner_training.crop": COUNT,
    "gmm.refiner_training.lr": RATE,
    "gmm.refiner_training.eval_every": COUNT,
    "gmm.refiner_training.patience": whole_number(0),
    "gmm.refiner_training.select_on": one_of(*REFINER_SELECTION),
    "gmm.refiner_training.logit_noise": WEIGHT,
    "gmm.refiner_training.logit_scale": WEIGHT,
    "gmm.refiner_training.toy_fraction": FRACTION,
    "gmm.refiner_training.unroll": COUNT,
    "gmm.refiner_training.seed": SEED,
    "evaluate.align": one_of(*ALIGNMENTS),
    "evaluate.max_time_difference": number(above=0),
    "evaluate.lpips": one_of(*LPIPS_NETS),
    "evaluate.lpips_backbone": or_null(TEXT),
    "evaluate.lpips_heads": or_null(TEXT),
    "report.strip_frames": whole_number(1),
    "report.viewer_points": whole_number(1),
    "report.ablation_dir": TEXT,
}

PARAMETERS = ParameterSchema(KEYS, SECTIONS)
check_parameters = PARAMETERS.problems
"""The engine's parameter hook (see ggd_flow.engine.hooks)."""
