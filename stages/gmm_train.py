"""Stage ``gmm_train``: train the motion model on the catalog's training split, early-stopped on its
validation split; writes ``data/models/gmm/<backbone>.pt`` (see docs/gmm.md).

Runs only when asked for (``ggd-flow run --stage gmm_train``) or when ``masks.model: trained``
makes the masks stage need it. The split is ``gmm.train_sequences`` / ``gmm.val_sequences``;
toy sequences in it count as synthetic (drawn with probability ``gmm.toy_fraction``). While it
trains, a resumable checkpoint ``<backbone>.resume.pt`` is kept next to the output, so a killed
run continues where it stopped (``ggd_flow.motion.fit``); it is deleted once the model is saved.
With ``gmm.refine`` the pixel refiner is trained next on the frozen GMM's outputs and stored in the
same checkpoint.
"""

from __future__ import annotations

from ggd_flow.engine.stage import InputRef, Stage, StepContext


def training_inputs(ctx: StepContext) -> list[InputRef]:
    from ggd_flow.motion.training_data import check_split, training_datasets

    train, val = check_split(ctx.param("gmm.train_sequences"), ctx.param("gmm.val_sequences"), ctx.catalog.sequences)
    return [InputRef(name, seq) for seq in train + val for name in training_datasets(ctx.param("gmm.refine"))]


def check_inputs(ctx: StepContext) -> list[str]:
    """Before the plan runs: the DAVIS data the split names must be on disk (one message saying
    what to get and where to set it, rather than one per sequence and frame)."""
    from pathlib import Path

    from ggd_flow.io.davis import DAVIS_QUALITY
    from ggd_flow.io.spec import davis_root
    from ggd_flow.motion.training_data import check_split, missing_davis_message

    train, val = check_split(ctx.param("gmm.train_sequences"), ctx.param("gmm.val_sequences"), ctx.catalog.sequences)
    missing, files = {}, []
    for seq in train + val:
        entry = ctx.catalog.sequences[seq]
        if entry.get("source") != "davis":
            continue
        root = davis_root(entry, ctx.catalog.sequences)  # a pasted composite: its background's
        folder = Path(root or "<no DAVIS root>") / "JPEGImages" / DAVIS_QUALITY / str(entry["sequence"])
        if not folder.is_dir():
            missing[seq] = str(folder)
            files.append(str(ctx.catalog.sequence_files.get(seq)))
    message = missing_davis_message(missing, files[0] if files else "")
    return [message] if message else []


def run(ctx: StepContext) -> dict:
    from ggd_flow.motion.fit import ResumeFile, fit_motion_model
    from ggd_flow.motion.training_config import GMMTrainingParams
    from ggd_flow.motion.training_data import (check_feature_attributes, check_split, is_pasted, is_synthetic,
                                               load_training_sequence)

    params = GMMTrainingParams.from_params(ctx.param("gmm"))  # all of it, so a bad refiner setting fails now
    train_names, val_names = check_split(params.train_sequences, params.val_sequences, ctx.catalog.sequences)
    backbone, patch_size = check_feature_attributes(
        {seq: dict(ctx.load("features", seq).attrs) for seq in train_names + val_names}, ctx.param("features.backbone"))

    def load(names: list[str], desc: str) -> list:
        return [load_training_sequence(seq, ctx.load("features", seq), ctx.load("gt_masks", seq), ctx.load("flow", seq),
                                       ctx.load("frames", seq) if params.refine else None,
                                       synthetic=is_synthetic(ctx.catalog.sequences[seq]), use_cue=params.use_cue,
                                       dense_flow=params.uses_dense_flow, pasted=is_pasted(ctx.catalog.sequences[seq]))
                for seq in ctx.progress(names, desc=desc)]

    train = load(train_names, "loading training sequences")
    val = load(val_names, "loading validation sequences")
    resume = ResumeFile.next_to(ctx.catalog.dataset("gmm_model", None).filepath)
    checkpoint, summary = fit_motion_model(params, train, val, backbone, patch_size,
                                           dict(ctx.load("flow", train_names[0]).attrs), resume, log=ctx.log.info)
    ctx.save("gmm_model", checkpoint)
    resume.discard()
    return summary


STAGE = Stage(
    name="gmm_train",
    version="1",
    per_sequence=False,
    outputs=("gmm_model",),
    params=("gmm", "features.backbone"),
    extra_inputs=training_inputs,
    check_inputs=check_inputs,
    on_demand=True,
    run=run,
    description="train the motion model (GMM) on gmm.train_sequences, early-stopped on gmm.val_sequences",
)
