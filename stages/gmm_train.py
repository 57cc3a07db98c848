"""Stage ``gmm_train``: train the motion model on the catalog's training split, early-stopped on its
validation split; writes ``data/models/gmm/<backbone>.pt`` (see docs/gmm.md).

Runs only when asked for (``ggd-flow run --stage gmm_train``) or when ``masks.model: trained``
makes the masks stage need it. The split is ``gmm.train_sequences`` / ``gmm.val_sequences``;
toy sequences in it count as synthetic (drawn with probability ``gmm.toy_fraction``). While it
trains, a resumable checkpoint ``<backbone>.resume.pt`` is kept next to the output, so a killed
run continues where it stopped; it is deleted when training ends. With ``gmm.refine`` the pixel
refiner is trained next on the frozen GMM's outputs and stored in the same checkpoint.
"""

from __future__ import annotations

from ggd_flow.engine.stage import InputRef, Stage, StepContext


TRAINING_FLOW_KEYS = ("preset", "dis_finest_scale", "dis_patch_size", "dis_patch_stride", "ego_motion")
"""Flow-artifact attributes a checkpoint records (None: the preset's value, or an artifact older than the key)."""


def split_sequences(ctx: StepContext) -> tuple[list[str], list[str]]:
    """``(train, val)`` sequence names from ``gmm.train_sequences`` / ``gmm.val_sequences``, checked."""
    from ggd_flow.errors import CatalogError

    train = list(ctx.param("gmm.train_sequences"))
    val = list(ctx.param("gmm.val_sequences"))
    known = set(ctx.catalog.sequences)
    unknown = [s for s in train + val if s not in known]
    if unknown:
        raise CatalogError(
            f"gmm.train_sequences / gmm.val_sequences name {unknown}, which are not in the catalog's sequences "
            f"({sorted(known)}); add them (e.g. --catalog catalogs/davis.yaml) or fix the lists"
        )
    overlap = sorted(set(train) & set(val))
    if overlap or not train or not val:
        raise CatalogError(
            f"gmm split: training {train} and validation {val} must both be non-empty and disjoint (shared: {overlap})"
        )
    return train, val


def training_inputs(ctx: StepContext) -> list[InputRef]:
    train, val = split_sequences(ctx)
    names = ("features", "flow", "gt_masks") + (("frames",) if ctx.param("gmm.refine") else ())
    return [InputRef(name, seq) for seq in train + val for name in names]


def load_sequence(ctx: StepContext, seq: str, use_cue: bool, pixels: bool = False, dense_flow: bool = False):
    """One sequence's arrays, read into memory (features float16 as stored: a few MB per sequence;
    with ``pixels`` also the RGB frames and the dense residual the refiner trains on, ~30 MB more,
    and with ``dense_flow`` the flow a refiner with the memory input needs, ~30 MB more)."""
    import numpy as np

    from ggd_flow.errors import InputDataError
    from ggd_flow.motion.train import TrainingSequence

    features = ctx.load("features", seq)
    masks = ctx.load("gt_masks", seq)
    flow = ctx.load("flow", seq)
    frames = ctx.load("frames", seq) if pixels else None
    if (features.shape[0] != masks.shape[0] or flow["cue"].shape[:3] != features.shape[:3]
            or (pixels and (frames.shape[:3] != masks.shape or flow["residual"].shape[:3] != masks.shape))
            or (dense_flow and flow["flow"].shape[:3] != masks.shape)):
        raise InputDataError(
            f"sequence '{seq}': features {features.shape}, gt_masks {masks.shape}, flow cue {flow['cue'].shape}"
            + (f", frames {frames.shape}, flow residual {flow['residual'].shape} and flow {flow['flow'].shape}" if pixels else "")
            + " disagree on frames, size or patch grid; re-run ingest, features and flow for it"
        )
    return TrainingSequence(
        name=seq,
        features=np.asarray(features[:]),
        masks=np.asarray(masks[:], bool),
        cue=np.asarray(flow["cue"][:], np.float32) if use_cue else None,
        synthetic=ctx.catalog.sequences[seq].get("source") == "toy",
        frames=np.asarray(frames[:]) if pixels else None,
        residual=np.asarray(flow["residual"][:]) if pixels else None,
        flow=np.asarray(flow["flow"][:]) if dense_flow else None,
    )


def run(ctx: StepContext) -> dict:
    from dataclasses import asdict

    import torch

    from ggd_flow.errors import InputDataError
    from ggd_flow.motion.infer import evaluate_gmm, load_gmm
    from ggd_flow.motion.refine import RefinerConfig, RefinerTrainConfig, train_refiner
    from ggd_flow.motion.train import TrainConfig, model_config_from_params, train_gmm

    if ctx.torch_threads:
        torch.set_num_threads(ctx.torch_threads)
    train_names, val_names = split_sequences(ctx)
    params = dict(ctx.param("gmm"))
    use_cue = bool(params.get("use_cue", True))
    refine = bool(params.get("refine", False))
    # Parsed before the GMM trains, so a bad refiner setting fails at once, not minutes later.
    refiner_config = RefinerConfig.from_dict(dict(params.get("refiner") or {}))
    refiner_training = RefinerTrainConfig.from_dict(dict(params.get("refiner_training") or {}))
    memory = refine and refiner_config.use_previous

    def load(names: list[str], desc: str) -> list:
        return [load_sequence(ctx, s, use_cue, refine, memory) for s in ctx.progress(names, desc=desc)]

    train = load(train_names, "loading training sequences")
    val = load(val_names, "loading validation sequences")
    attrs = dict(ctx.load("features", train_names[0]).attrs)
    backbone, patch_size = attrs.get("backbone"), attrs.get("patch_size")
    for seq in train_names + val_names:
        other = dict(ctx.load("features", seq).attrs)
        if (other.get("backbone"), other.get("patch_size")) != (backbone, patch_size):
            raise InputDataError(
                f"features of '{seq}' are {other.get('backbone')}/{other.get('patch_size')} px but those of "
                f"'{train_names[0]}' are {backbone}/{patch_size} px; re-run the features stage for all of them"
            )
    if backbone != ctx.param("features.backbone"):
        raise InputDataError(
            f"features of '{train_names[0]}' were made with '{backbone}', the catalog asks for "
            f"'{ctx.param('features.backbone')}'; re-run the features stage"
        )
    flow_attrs = dict(ctx.load("flow", train_names[0]).attrs)
    model_config = model_config_from_params(params, feature_dim=int(train[0].features.shape[-1]))
    train_config = TrainConfig.from_params(params)
    dilation_radius = int(params.get("val_dilation_radius", 2))
    meta = {
        "backbone": backbone,
        "patch_size": int(patch_size),
        "cue": {"channels": model_config.cue_channels, "source": "03_flow cue (ego-motion residual, 1 % of diagonal)"},
        "split": {"train": train_names, "val": val_names},
        # The flow the cue and residual came from; a model may run on another (docs/gmm.md, "Flow resolution").
        "flow": {key: flow_attrs.get(key) for key in TRAINING_FLOW_KEYS},
        "val_dilation_radius": dilation_radius,
    }
    resume_path = ctx.catalog.dataset("gmm_model", None).filepath.with_suffix(".resume.pt")
    resume = None
    if resume_path.exists():
        candidate = torch.load(resume_path, map_location="cpu", weights_only=True)
        same = all(candidate.get(k) == v for k, v in meta.items()) and candidate.get("config") == model_config.to_dict()
        if same and candidate.get("train_config") == asdict(train_config):
            resume = candidate
            ctx.log.info("gmm_train: resuming from %s at step %s", resume_path, candidate["step"])
        else:
            ctx.log.info("gmm_train: ignoring %s (made with other settings)", resume_path)

    def keep(checkpoint: dict) -> None:
        resume_path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(checkpoint, resume_path.with_suffix(".tmp"))
        resume_path.with_suffix(".tmp").replace(resume_path)

    if resume is not None and resume.get("gmm_finished"):
        ctx.log.info("gmm_train: the GMM in %s is finished; training its refiner", resume_path)
        checkpoint = {k: v for k, v in resume.items() if k not in ("last_state_dict", "gmm_finished")}
    else:
        checkpoint = train_gmm(
            model_config, train_config, train, lambda model: evaluate_gmm(model, val, dilation_radius), meta,
            resume=resume, on_checkpoint=keep, log=ctx.log.info,
        ).checkpoint
    summary = {"steps": checkpoint["step"], "best_step": checkpoint["best_step"], "val_J": round(checkpoint["metrics"]["J"], 4)}
    if refine:
        # The GMM phase is resumable; this phase (a few minutes) restarts from the finished GMM if killed.
        keep({**checkpoint, "last_state_dict": checkpoint["state_dict"], "gmm_finished": True})
        gmm = load_gmm(checkpoint, "the GMM just trained")
        checkpoint = {**checkpoint, "refiner": train_refiner(
            gmm, refiner_config, refiner_training, train_config, train,
            lambda refiner: evaluate_gmm(gmm, val, dilation_radius, refiner), log=ctx.log.info,
        )}
        summary["refined_val_J"] = round(checkpoint["refiner"]["metrics"]["J"], 4)
    ctx.save("gmm_model", checkpoint)
    resume_path.unlink(missing_ok=True)
    return summary


STAGE = Stage(
    name="gmm_train",
    version="1",
    per_sequence=False,
    outputs=("gmm_model",),
    params=("gmm", "features.backbone"),
    extra_inputs=training_inputs,
    on_demand=True,
    run=run,
    description="train the motion model (GMM) on gmm.train_sequences, early-stopped on gmm.val_sequences",
)
