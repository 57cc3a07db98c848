"""The ``ggd-flow`` command line: run, status, show, list, params, clean, toy, masks-report, ate, composite.

Only light modules are imported at start-up so that ``status`` and a no-op ``run`` stay fast;
stages import torch and friends when they actually run.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import shlex
import sys
from pathlib import Path

from ggd_flow import __version__
from ggd_flow.errors import GGDError


def _common(parser: argparse.ArgumentParser, suppress: bool) -> None:
    default = (lambda value: argparse.SUPPRESS) if suppress else (lambda value: value)
    parser.add_argument("--catalog", action="append", default=default(None), metavar="FILE",
                        help="extra catalog file merged over the default catalog.yaml (repeatable)")
    parser.add_argument("--base-catalog", default=default(None), metavar="FILE",
                        help="the default catalog (default: $GGD_FLOW_CATALOG, else ./catalog.yaml)")
    parser.add_argument("--data-dir", default=default(None), metavar="DIR", help="root of every artifact instead of data/")
    parser.add_argument("--params", action="append", default=default(None), metavar="KEY=VALUE",
                        help="override a parameter, e.g. --params masks.dilation_radius=3 (repeatable)")
    parser.add_argument("-v", "--verbose", action="store_true", default=default(False), help="debug logging")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ggd-flow", description="GGD-SLAM as a pipeline of cached stages.")
    parser.add_argument("--version", action="version", version=f"ggd-flow {__version__}")
    _common(parser, suppress=False)
    commands = parser.add_subparsers(dest="command", required=True)

    run = commands.add_parser("run", help="run stale stages (all by default)")
    _common(run, suppress=True)
    which = run.add_mutually_exclusive_group()
    which.add_argument("--stage", help="run this stage and whatever it needs that is stale")
    which.add_argument("--only", help="run this stage alone; fails if an input is missing")
    run.add_argument("--from", dest="from_stage", metavar="STAGE", help="run this stage and everything downstream")
    run.add_argument("--to", dest="to_stage", metavar="STAGE", help="run everything up to and including this stage")
    run.add_argument("--seq", action="append", metavar="NAME", help="sequence name or glob (repeatable)")
    run.add_argument("--force", action="store_true", help="re-run the selected steps even if up to date")
    run.add_argument("--dry-run", action="store_true", help="print the plan and why each step runs")
    run.add_argument("--workers", type=int, metavar="N", help="run steps on a local dask cluster of N processes")
    run.add_argument("--scheduler", metavar="URL", help="submit steps to an existing dask scheduler (tcp://host:port)")
    run.add_argument("--lock-wait", type=float, default=None, metavar="SECONDS",
                     help="how long to wait for another run on the same data dir (default: as long as it takes)")

    status = commands.add_parser("status", help="stage x sequence table: fresh / stale (why) / missing")
    _common(status, suppress=True)
    status.add_argument("--seq", action="append", metavar="NAME")

    show = commands.add_parser("show", help="describe an artifact (zarr: shape, dtype, chunks, stats; parquet: schema, head)")
    _common(show, suppress=True)
    show.add_argument("dataset", help="dataset name, or NAME/ARRAY for an array inside a zarr group (masks/prob)")
    show.add_argument("--seq", help="sequence (required for per-sequence datasets)")
    show.add_argument("--frame", type=int, help="frame index to dump with --png")
    show.add_argument("--png", metavar="FILE", help="write frame --frame as a PNG image")
    show.add_argument("--head", type=int, default=5, help="rows of a table to print")

    listing = commands.add_parser("list", help="sequences, stages and datasets")
    _common(listing, suppress=True)

    params = commands.add_parser("params", help="effective parameters after every overlay, each with where it came from")
    _common(params, suppress=True)
    params.add_argument("--seq", metavar="NAME", help="include this sequence's own params: overlay")

    clean = commands.add_parser("clean", help="remove artifacts and manifests of the selected steps (under the data directory only)")
    _common(clean, suppress=True)
    clean.add_argument("--stage", action="append", metavar="NAME", help="stage whose outputs to remove (repeatable; default: all)")
    clean.add_argument("--seq", action="append", metavar="NAME",
                       help="sequence name or glob (repeatable; default: all, and then global stages too)")
    clean.add_argument("--dry-run", action="store_true", help="print what would be removed, remove nothing")
    clean.add_argument("--lock-wait", type=float, default=None, metavar="SECONDS",
                       help="how long to wait for another run on the same data dir (default: as long as it takes)")

    toy = commands.add_parser("toy", help="write a synthetic dynamic scene in the TUM layout")
    _common(toy, suppress=True)
    toy.add_argument("out_dir")
    toy.add_argument("--seed", type=int, default=0)
    toy.add_argument("--frames", type=int, default=120)
    toy.add_argument("--size", default="240x320", metavar="HxW")
    toy.add_argument("--movers", type=int, default=2)
    toy.add_argument("--articulated", action="store_true", help="people with swinging legs and arms (non-rigid movers)")

    composite = commands.add_parser("composite", help="paste moving DAVIS objects onto a static TUM-layout sequence (frames + masks)")
    _common(composite, suppress=True)
    composite.add_argument("out_dir")
    composite.add_argument("--background", required=True, metavar="DIR", help="TUM-layout sequence with a camera.yaml")
    composite.add_argument("--davis", required=True, metavar="DIR", help="DAVIS 2016 root (holding JPEGImages/ and Annotations/)")
    composite.add_argument("--objects", type=int, metavar="N", help="number of objects (default 1)")
    composite.add_argument("--coverage", type=float, metavar="F", help="target mean fraction of the frame they cover (default 0.12)")
    composite.add_argument("--seed", type=int, metavar="S", help="random seed (default 0)")
    composite.add_argument("--sequences", metavar="A,B,...", help="DAVIS sequences to take objects from (default breakdance,dog)")

    masks_report = commands.add_parser("masks-report", help="J and F of the motion masks per sequence (from mask_eval)")
    _common(masks_report, suppress=True)
    masks_report.add_argument("--seq", action="append", metavar="NAME")

    report = commands.add_parser("report", help="bring the run report up to date (08_reporting/report.html) and print its main tables")
    _common(report, suppress=True)
    report.add_argument("--lock-wait", type=float, default=None, metavar="SECONDS", help="wait this long for another run's lock")

    ate = commands.add_parser("ate", help="absolute trajectory error of a TUM trajectory against ground truth (like evo_ape), JSON in metres")
    ate.add_argument("reference", metavar="GT.txt", help="ground-truth TUM trajectory (timestamp tx ty tz qx qy qz qw)")
    ate.add_argument("estimate", metavar="EST.txt", help="estimated TUM trajectory")
    ate.add_argument("--align", choices=("se3", "sim3", "none"), default="sim3",
                     help="Umeyama alignment of the estimate: sim3 (default: monocular scale is arbitrary), se3, none")
    ate.add_argument("--max-diff", type=float, default=0.01, metavar="SECONDS", help="largest timestamp difference of a matched pair (evo's default)")
    return parser


def _catalog(args):
    from ggd_flow.engine.catalog import default_catalog_path, load_catalog

    base = Path(args.base_catalog) if args.base_catalog else default_catalog_path()
    files = [base] + [Path(f) for f in (args.catalog or [])]
    return load_catalog(files, args.params or [], Path(args.data_dir) if args.data_dir else None)


def cmd_run(args) -> int:
    from ggd_flow.engine.lock import data_dir_lock
    from ggd_flow.engine.runner import Pipeline, step_label

    catalog = _catalog(args)
    with data_dir_lock(catalog.data_dir, args.lock_wait):
        pipeline = Pipeline(catalog)
        plan, notes = pipeline.plan(
            stage=args.stage, only=args.only, from_stage=args.from_stage, to_stage=args.to_stage,
            seqs=args.seq, force=args.force,
        )
        for note in notes:
            print(note)
        if args.dry_run or not plan:
            for step in plan:
                print(f"would run {step_label(step.key)}: {'; '.join(step.reasons)}")
            if not plan:
                print("everything is up to date")
            pipeline.file_hashes.flush()
            return 0
        if args.workers or args.scheduler:
            from ggd_flow.engine.parallel import run_dask

            run_dask(pipeline, plan, args.workers, args.scheduler)
        else:
            from ggd_flow.engine.parallel import run_sequential

            run_sequential(pipeline, plan)
    print(f"done: {len(plan)} step(s)")
    print(pasteable(_next_steps(pipeline, plan), args))
    return 0


def _next_steps(pipeline, plan) -> str:
    """Where the outputs of this run are and what to look at next."""
    catalog = pipeline.catalog
    lines = [f"outputs are under {catalog.data_dir}:"]
    ran: dict[str, list] = {}
    for step in plan:
        ran.setdefault(step.key[0], []).append(step.key[1])
    example = None
    for name, seqs in ran.items():
        for output in pipeline.stages[name].outputs:
            pattern = str(catalog.datasets[output]["filepath"])
            lines.append(f"  {name:<10} {output:<13} {pattern}")
            example = (output, seqs[0])
    lines.append("next: ggd-flow status  (what is fresh, stale or missing)")
    if example:
        output, seq = example
        lines.append(f"      ggd-flow show {output}" + (f" --seq {seq}" if seq else "") + "  (shape, dtype, statistics or a table's head)")
    if "evaluate" in ran:
        folders = sorted({str(catalog.datasets[o]["filepath"]).split("/")[0] + "/" for o in pipeline.stages["evaluate"].outputs})
        lines.append(f"      evaluation tables: {', '.join(str(catalog.data_dir / f) + '/' for f in folders)}")
    return "\n".join(lines)


CATALOG_COMMANDS = ("run", "status", "show", "list", "params", "clean", "masks-report")
"""Commands that read the catalog: a hint naming one must carry the user's catalogs, data directory and parameters."""
_HINT = re.compile(r"\bggd-flow (?=(?:" + "|".join(map(re.escape, CATALOG_COMMANDS)) + r")\b)")


def pasteable(text: str, args) -> str:
    """``text`` with every ``ggd-flow <command>`` it suggests completed with this invocation's ``--base-catalog``,
    ``--catalog``, ``--data-dir`` and ``--params`` (shell-quoted), so that pasting it acts on the same data."""
    words = ["--base-catalog", args.base_catalog] if args.base_catalog else []
    for extra in args.catalog or []:
        words += ["--catalog", extra]
    if args.data_dir:
        words += ["--data-dir", args.data_dir]
    for override in args.params or []:
        words += ["--params", override]
    if not words:
        return text
    prefix = "ggd-flow " + " ".join(shlex.quote(word) for word in words) + " "
    return _HINT.sub(lambda _: prefix, text)


def cmd_params(args) -> int:
    import yaml

    from ggd_flow.engine.catalog import parameter_sources

    catalog = _catalog(args)
    rows = parameter_sources(catalog, args.seq)
    texts = []
    for _, value, _ in rows:
        text = yaml.safe_dump(value, default_flow_style=True, width=10**6).strip()
        texts.append(text[:-4].strip() if text.endswith("\n...") else text)
    width = max((len(f"{k}: {t}") for (k, _, _), t in zip(rows, texts)), default=0)
    for (dotted, _, source), text in zip(rows, texts):
        print(f"{f'{dotted}: {text}':<{width}}  # from {source}")
    return 0


def cmd_clean(args) -> int:
    from ggd_flow.engine.lock import data_dir_lock
    from ggd_flow.engine.runner import Pipeline, _remove, step_label

    catalog = _catalog(args)
    pipeline = Pipeline(catalog)
    for name in args.stage or []:
        if name not in pipeline.stages:
            raise GGDError(f"unknown stage '{name}'; stages: {', '.join(pipeline.stages)}")
    seqs = catalog.select_sequences(args.seq)
    root = catalog.data_dir.resolve()
    targets: list[tuple[str, Path]] = []
    for name in args.stage or list(pipeline.stages):
        stage = pipeline.stages[name]
        if not stage.per_sequence and args.seq:
            continue  # a global step belongs to no one sequence
        for key in pipeline.steps_of(name, seqs):
            targets.append((step_label(key), pipeline.manifest_path(key)))  # the manifest first: never trusted without outputs
            targets += [(step_label(key), catalog.dataset(output, key[1]).filepath) for output in stage.outputs]
    outside = [str(path) for _, path in targets if not path.resolve().is_relative_to(root) or path.resolve() == root]
    if outside:
        raise GGDError(f"refusing to clean: {', '.join(outside)} is outside the data directory {root}; "
                       "remove it by hand, or narrow the selection with --stage/--seq")
    verb = "would remove" if args.dry_run else "removing"
    removed = 0
    with data_dir_lock(catalog.data_dir, args.lock_wait):
        for label, path in targets:
            if not (path.exists() or path.is_symlink()):
                continue
            print(f"{verb} {label}: {path}")
            removed += 1
            if not args.dry_run:
                _remove(path)
    if not removed:
        print("nothing to remove")
    elif args.dry_run:
        print(f"dry run: {removed} path(s) would be removed; nothing was removed")
    else:
        print(pasteable(f"removed {removed} path(s); rebuild them with: ggd-flow run", args))
    return 0


def cmd_status(args) -> int:
    from ggd_flow.engine.runner import Pipeline

    catalog = _catalog(args)
    pipeline = Pipeline(catalog)
    seqs = catalog.select_sequences(args.seq)
    rows = []
    for name, stage in pipeline.stages.items():
        for key in pipeline.steps_of(name, seqs):
            on_demand = f" (runs on demand: ggd-flow run --stage {name})" if stage.on_demand else ""
            try:
                state = pipeline.state(key)
            except GGDError as exc:  # one unplannable step (e.g. a bad split) must not hide the rest
                if stage.on_demand:  # nobody asked for it: a step that needs it shows the error itself
                    rows.append((name, key[1] or "*", "on demand", f"not run unless asked for; as configured it would fail: {exc}"))
                else:
                    rows.append((name, key[1] or "*", "error", str(exc)))
                continue
            rows.append((name, key[1] or "*", state.status, "; ".join(state.reasons) + on_demand))
    pipeline.file_hashes.flush()
    widths = [max(len(r[i]) for r in rows + [("stage", "sequence", "state", "")]) for i in range(3)]
    print(f"{'stage':<{widths[0]}}  {'sequence':<{widths[1]}}  {'state':<{widths[2]}}  why")
    for row in rows:
        print(pasteable(f"{row[0]:<{widths[0]}}  {row[1]:<{widths[1]}}  {row[2]:<{widths[2]}}  {row[3]}", args))
    return 0


def cmd_list(args) -> int:
    from ggd_flow.engine.runner import Pipeline

    catalog = _catalog(args)
    pipeline = Pipeline(catalog)
    print(f"data directory: {catalog.data_dir}\n\nsequences:")
    for name, entry in catalog.sequences.items():
        print(f"  {name:<20} {entry.get('source', '-'):<9} {entry.get('path', '(generated)')}")
    print("\nstages:")
    for stage in pipeline.stages.values():
        reads = ", ".join(stage.inputs + stage.optional_inputs) or "-"
        mark = "" if stage.implemented else "  [not implemented yet]"
        print(f"  {stage.name:<10} {reads} -> {', '.join(stage.outputs)}{mark}")
    print("\ndatasets:")
    for name, entry in catalog.datasets.items():
        print(f"  {name:<13} {entry['type']:<15} {entry['filepath']}")
    return 0


SHOWN_WITH_FRAME = {"masks": ("mask", "over"), "renders": ("rgb", "beside")}
"""Groups whose ``--png`` (without an array named) shows one of their arrays with the sequence's frame:
the motion mask over it, the map's render beside it."""


def cmd_show(args) -> int:
    from ggd_flow.engine.inspect import describe_dataset, frame_picture, write_png
    from ggd_flow.engine.runner import Pipeline
    from ggd_flow.engine.stage import run_command

    catalog = _catalog(args)
    name, _, array = args.dataset.partition("/")
    if name not in catalog.datasets:
        raise GGDError(f"unknown dataset '{name}'; known: {', '.join(catalog.datasets)}")
    entry = catalog.datasets[name]
    if "{seq}" in str(entry["filepath"]) and not args.seq:
        raise GGDError(f"dataset '{name}' is per sequence: add --seq NAME (sequences: {', '.join(catalog.sequences)})")
    if args.png and args.frame is None:
        raise GGDError("--png needs --frame INDEX")
    dataset = catalog.dataset(name, args.seq)
    if not dataset.exists():
        producer = Pipeline(catalog).producers.get(name)
        build = f"; build it with: {run_command(producer, args.seq)}" if producer else ""
        raise GGDError(f"{dataset.filepath} does not exist yet{build}")
    print(describe_dataset(dataset, array or None, args.head))
    if args.png:
        if not array and name in SHOWN_WITH_FRAME:
            image, meaning = _with_frame(catalog, dataset, name, args.seq, args.frame)
        else:
            image, meaning = frame_picture(dataset, array or None, args.frame)
        print(f"wrote {write_png(image, Path(args.png))}: {meaning}")
    return 0


def _with_frame(catalog, dataset, name: str, seq: str, frame: int):
    """Frame ``frame`` of the sequence with the array of group ``name`` that :data:`SHOWN_WITH_FRAME` names; and what it shows."""
    import numpy as np

    from ggd_flow.engine.inspect import frame_to_image, overlay_mask, side_by_side

    part, placement = SHOWN_WITH_FRAME[name]
    group = dataset.load()
    if part not in group:
        raise GGDError(f"{dataset.filepath} has no array '{part}' (it holds {sorted(group.keys())}); name one: {name}/ARRAY")
    frames = catalog.dataset("frames", seq)
    if not frames.exists():
        raise GGDError(f"{frames.filepath} does not exist, so {name} cannot be shown over its frame; show one array: {name}/{part}")
    shown, rgb = group[part], frames.load()
    if not 0 <= frame < min(shown.shape[0], rgb.shape[0]):
        raise GGDError(f"--frame {frame} is out of range: {dataset.filepath}/{part} has {shown.shape[0]} frames, {frames.filepath} {rgb.shape[0]}")
    picture, rgb = np.asarray(shown[frame]), np.asarray(rgb[frame])
    if picture.shape[:2] != rgb.shape[:2]:
        raise GGDError(f"{dataset.filepath}/{part} is {picture.shape[1]}x{picture.shape[0]} but the frames are "
                       f"{rgb.shape[1]}x{rgb.shape[0]}; re-run the stage that wrote it")
    if placement == "over":
        return overlay_mask(rgb, picture.astype(bool)), f"frame {frame} of {frames.filepath} with {name}/{part} (True) tinted red"
    image, meaning = frame_to_image(picture, str(shown.attrs.get("units", "")))
    return side_by_side(rgb, image), f"frame {frame}: left {frames.filepath}, right {dataset.filepath}/{part} ({meaning})"


def cmd_toy(args) -> int:
    from ggd_flow.io.toy_writer import write_toy_sequence
    from ggd_flow.toy import ToyConfig

    config = ToyConfig.from_options({"seed": args.seed, "frames": args.frames, "size": args.size, "movers": args.movers,
                                    "articulated": args.articulated}, where="ggd-flow toy")
    out = write_toy_sequence(Path(args.out_dir), config)
    print(f"wrote {config.frames} frames to {out}")
    return 0


def cmd_composite(args) -> int:
    from ggd_flow.io.composite import CompositeConfig, read_stamp, write_composite_sequence

    options = {"objects": args.objects, "coverage": args.coverage, "seed": args.seed,
               "sequences": tuple(s.strip() for s in args.sequences.split(",") if s.strip()) if args.sequences is not None else None}
    config = CompositeConfig(**{key: value for key, value in options.items() if value is not None})
    out = write_composite_sequence(Path(args.out_dir), Path(args.background), Path(args.davis), config)
    stamp = read_stamp(out)
    for i, obj in enumerate(stamp["objects"]):
        frames = ", ".join(f"{first}..{last}" for first, last in obj["davis_frames"])
        print(f"object {i}: DAVIS '{obj['sequence']}' frames {frames}, scale {obj['scale']:.2f}, "
              f"drift {obj['drift_px'][0]:+.0f},{obj['drift_px'][1]:+.0f} px")
    low, high = stamp["coverage_range"]
    print(f"wrote {stamp['frames']} frames and masks to {out}; mean mask coverage {stamp['mean_coverage']:.3f} "
          f"(target {config.coverage:g}, per frame {low:.3f}..{high:.3f})")
    return 0


def cmd_masks_report(args) -> int:
    from ggd_flow.metrics.masks import summarise_mask_metrics

    catalog = _catalog(args)
    tables = {}
    for seq in catalog.select_sequences(args.seq):
        dataset = catalog.dataset("mask_metrics", seq)
        if dataset.exists():
            tables[seq] = dataset.load()
    if not tables:
        raise GGDError("no mask metrics yet; build them with: ggd-flow run --stage mask_eval")
    print(summarise_mask_metrics(tables).to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    return 0


def cmd_report(args) -> int:
    from ggd_flow.engine.lock import data_dir_lock
    from ggd_flow.engine.parallel import run_sequential
    from ggd_flow.engine.runner import Pipeline

    catalog = _catalog(args)
    with data_dir_lock(catalog.data_dir, args.lock_wait):
        pipeline = Pipeline(catalog)
        plan, _ = pipeline.plan(stage="report")
        run_sequential(pipeline, plan)  # the stage prints the tables when it runs
    if not plan:  # up to date: the tables and the path, as the stage printed them
        print(catalog.dataset("report", None).load()["terminal"])
        print(f"report: {catalog.dataset('report_html', None).filepath}")
    return 0


def cmd_ate(args) -> int:
    from ggd_flow.errors import InputDataError
    from ggd_flow.io.poses import read_poses
    from ggd_flow.metrics.trajectory import evaluate_trajectory

    trajectories = []
    for path in (Path(args.reference), Path(args.estimate)):
        if not path.is_file():
            raise InputDataError(f"trajectory file {path} does not exist or is not a file; give a TUM trajectory 'timestamp tx ty tz qx qy qz qw'")
        trajectories.append(read_poses(path))
    result = evaluate_trajectory(
        *trajectories, args.align, args.max_diff, reference_name=args.reference, estimate_name=args.estimate
    )
    print(json.dumps({key: result[key] for key in ("rmse", "mean", "median", "std", "min", "max", "pairs", "align", "scale")}))
    return 0


COMMANDS = {"run": cmd_run, "status": cmd_status, "list": cmd_list, "params": cmd_params, "clean": cmd_clean, "show": cmd_show, "toy": cmd_toy, "masks-report": cmd_masks_report,
            "ate": cmd_ate, "composite": cmd_composite, "report": cmd_report}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        return COMMANDS[args.command](args)
    except GGDError as exc:
        from ggd_flow.engine.runner import StepFailed

        print(f"error: {pasteable(str(exc), args)}", file=sys.stderr)
        return 1 if isinstance(exc, StepFailed) else 2
    except KeyboardInterrupt:
        print("interrupted; completed steps are kept, the next run redoes the rest", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
