"""The `marionette` command (argparse only). It parses arguments and calls the pipeline.

    marionette run --markers FILE [--marker-set NAME|FILE] [--character NAME|FILE]
                   [--skeleton FILE.json] [--static FILE]
                   [--config FILE.toml] [--units mm|m] [--up x|y|z] --out DIR
                   [--until STAGE] [--force STAGE] [--set SECTION.KEY=VALUE ...] [--cache DIR]
    marionette run --demo
    marionette status ...          (the options of run; says which stages are stale and why)
    marionette batch --markers GLOB [GLOB ...] [the options of run] --out DIR
                     [--subject REGEX] [--workers N | --scheduler tcp://HOST:PORT]
    marionette calibrate --markers FILE [FILE ...] [--static FILE] [--marker-set NAME|FILE]
                         [--config FILE.toml] [--set ...] [--units mm|m] [--up x|y|z]
                         [--force STAGE] [--cache DIR] --out DIR
    marionette show STAGE --out DIR [--cache DIR]
    marionette inspect FILE [--units mm|m] [--up x|y|z]
    marionette markers check SET TRIAL [--units mm|m] [--up x|y|z] [--static FILE]
    marionette markers draft TRIAL [--static FILE] [--out FILE.toml] [--no-names] [--prefix TEXT]
                             [--units mm|m] [--up x|y|z]
    marionette clean [--cache DIR] [--stage STAGE]

Run setup (the stage registry and its hooks, a trial's run inputs, the run config, the
demo) is `pipeline.setup`, shared with `marionette batch`.

Errors that Marionette raises on purpose (MarionetteError) print one line on stderr and exit
with status 2; anything else is a bug and propagates with its traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from mocap.errors import CacheError, FileFormatError, MarionetteError, PipelineError, format_choices
from mocap.io.atomic import atomic_write
from pipeline import setup
from pipeline.cache import Cache, resolve_cache_dir
from pipeline.engine import RunInput, StageDef, load_output
from pipeline.engine import run as run_pipeline
from pipeline.engine import status as pipeline_status
from pipeline.lock import LOCK_NAME, read_lock
from pipeline.progress import stage_progress
from pipeline.summary import estimate_warnings, format_run_summary, headlines

__all__ = ["build_parser", "main"]

log = logging.getLogger(__name__)

EXIT_USER_ERROR = 2
# `marionette batch`'s own defaults, where the config file and --set leave a key unset: a
# database run draws no preview video unless asked (`--set export.preview=true`).
BATCH_DEFAULTS = {"export": {"preview": False}}


# --- arguments ------------------------------------------------------------------------------

def _add_input_options(p: argparse.ArgumentParser, *, batch: bool = False,
                       calibrate: bool = False) -> None:
    """--markers and the options that say how to read it and what to run it with."""
    if batch:
        p.add_argument("--markers", metavar="GLOB", nargs="+", required=True,
                       help="marker files (.c3d or .trc): glob patterns (quote them; '**' "
                            "recurses) or file names; one trial per file")
    elif calibrate:
        p.add_argument("--markers", metavar="FILE", nargs="+", required=True,
                       help="trials of one subject (.c3d or .trc): file names or glob "
                            "patterns")
    else:
        p.add_argument("--markers", metavar="FILE", help="marker trajectories (.c3d or .trc)")
    p.add_argument("--marker-set", metavar="NAME|FILE",
                   help=f"built-in marker set or a marker-set TOML (default: "
                        f"{setup.DEFAULT_MARKER_SET})")
    if not calibrate:
        p.add_argument("--character", metavar="NAME|FILE", help="built-in character or a file")
        p.add_argument("--skeleton", metavar="FILE.json",
                       help="the actor's skeleton, given (an actor_skeleton.json of a run or "
                            "of `marionette calibrate`): the estimate fits none and runs "
                            "pass one on it")
    p.add_argument("--static", metavar="FILE",
                   help="a static (standing) trial of the subject" +
                        ("; may contain {subject} (with --subject)" if batch else ""))
    p.add_argument("--config", metavar="FILE.toml",
                   help="settings, one [section] per stage")
    p.add_argument("--units", choices=("mm", "m"),
                   help="units of the marker file, when it does not say or says wrongly")
    p.add_argument("--up", choices=("x", "y", "z"),
                   help="up axis of the marker file (default: detected)")


def _add_engine_options(p: argparse.ArgumentParser) -> None:
    """How the engine runs: --until, --force, --set, --cache."""
    p.add_argument("--until", metavar="STAGE", help="stop after this stage")
    p.add_argument("--force", metavar="STAGE", action="append", default=[],
                   help="recompute this stage even if cached ('all' for every stage); "
                        "repeatable")
    p.add_argument("--set", metavar="SECTION.KEY=VALUE", action="append", default=[],
                   dest="overrides", help="override one setting, e.g. simulate.method=ik; "
                                          "repeatable")
    p.add_argument("--cache", metavar="DIR",
                   help="cache folder (default: $MARIONETTE_CACHE or ./.marionette/cache)")


def _add_run_options(p: argparse.ArgumentParser) -> None:
    _add_input_options(p)
    p.add_argument("--out", metavar="DIR", help="output folder (OUT)")
    _add_engine_options(p)
    p.add_argument("--demo", action="store_true",
                   help=f"the sample of a source checkout: {setup.DEMO_MARKERS_REL} with "
                        f"marker set {setup.DEMO_MARKER_SET!r} and character "
                        f"{setup.DEMO_CHARACTER!r} into {setup.DEMO_OUT}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="marionette",
        description="Optical motion-capture markers to skeletal motion through a physical "
                    "model, as cached steps: estimate -> retarget -> simulate -> export.")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="log more (-v: info, -vv: debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _add_run_options(sub.add_parser("run", help="run the pipeline (cached)"))
    _add_run_options(sub.add_parser(
        "status", help="say which stages are fresh or stale, and why (runs nothing)"))
    batch = sub.add_parser(
        "batch", help="run the pipeline on many trials, in local processes or on a Dask cluster")
    _add_input_options(batch, batch=True)
    batch.add_argument("--out", metavar="DIR", required=True,
                       help="output folder: DIR/<trial>/ per trial, DIR/summary.csv and "
                            "DIR/summary.json")
    _add_engine_options(batch)
    batch.add_argument("--subject", metavar="REGEX",
                       help="the subject of each trial: the first group of REGEX matched on "
                            r"the file name (CMU: '(\d+)_\d+', HDM05: 'HDM_([a-z]+)_'); each "
                            "subject is calibrated once over its trials, and its trials run "
                            "with that skeleton (as with --skeleton)")
    where = batch.add_mutually_exclusive_group()
    where.add_argument("--workers", metavar="N", type=int,
                       help="local worker processes (default: the number of cores)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="a dask.distributed scheduler, e.g. tcp://10.0.0.5:8786; the cache "
                            "and DIR must be on a filesystem every worker sees")
    cal = sub.add_parser(
        "calibrate", help="fit one actor skeleton over several trials of one subject (cached); "
                          "use it with run/batch --skeleton")
    _add_input_options(cal, calibrate=True)
    cal.add_argument("--out", metavar="DIR", required=True,
                     help="output folder: DIR/actor_skeleton.json, DIR/report.json, "
                          "DIR/run.lock.json")
    cal.add_argument("--force", metavar="STAGE", action="append", default=[],
                     help="recompute this stage even if cached (calibrate, "
                          "export_calibration, or 'all')")
    cal.add_argument("--set", metavar="SECTION.KEY=VALUE", action="append", default=[],
                     dest="overrides", help="override one setting, e.g. estimate.n_fit_frames=300")
    cal.add_argument("--cache", metavar="DIR",
                     help="cache folder (default: $MARIONETTE_CACHE or ./.marionette/cache)")
    show = sub.add_parser("show", help="summary of one stage's result, and its debug pictures")
    show.add_argument("stage", metavar="STAGE")
    show.add_argument("--out", metavar="DIR", required=True,
                      help="the OUT of a run (its run.lock.json names the result)")
    show.add_argument("--cache", metavar="DIR", help="cache folder")
    inspect = sub.add_parser("inspect", help="markers, frames, rate, units, up axis, gaps")
    inspect.add_argument("file", metavar="FILE")
    inspect.add_argument("--units", choices=("mm", "m"))
    inspect.add_argument("--up", choices=("x", "y", "z"))
    markers = sub.add_parser("markers", help="marker sets: check one against a trial, or "
                                             "draft one from a trial")
    msub = markers.add_subparsers(dest="markers_command", metavar="ACTION", required=True)
    check = msub.add_parser(
        "check", help="per segment the markers a trial has, their rigidity, markers that "
                      "slide or swap, segments left without a frame")
    check.add_argument("set", metavar="SET", help="built-in marker set or a marker-set TOML")
    check.add_argument("trial", metavar="TRIAL", help="marker file (.c3d or .trc)")
    check.add_argument("--units", choices=("mm", "m"))
    check.add_argument("--up", choices=("x", "y", "z"))
    check.add_argument("--static", metavar="FILE",
                       help="a static trial of the subject (markers it adds are named as fixes)")
    draft = msub.add_parser(
        "draft", help="propose a marker set for a trial of an unknown layout (rigid clusters, "
                      "the tree of their joints, sides from the body's axes)")
    draft.add_argument("trial", metavar="TRIAL", help="marker file (.c3d or .trc) with motion")
    draft.add_argument("--static", metavar="FILE",
                       help="a static trial of the subject (markers only it has join their "
                            "nearest drafted marker's segment, for review)")
    draft.add_argument("--out", metavar="FILE.toml",
                       help="write the drafted marker set here (default: print it)")
    draft.add_argument("--no-names", action="store_true",
                       help="sides from the body's own axes only (names not consulted)")
    draft.add_argument("--prefix", metavar="TEXT",
                       help="draft only the markers whose names start with TEXT (one subject "
                            "of a trial that holds several, e.g. Human1:)")
    draft.add_argument("--units", choices=("mm", "m"))
    draft.add_argument("--up", choices=("x", "y", "z"))
    clean = sub.add_parser("clean", help="delete cached results")
    clean.add_argument("--cache", metavar="DIR", help="cache folder")
    clean.add_argument("--stage", metavar="STAGE", help="only this stage's entries")
    return parser


# --- run setup (pipeline.setup) ---------------------------------------------------------------

def _registry() -> ModuleType:
    return setup.load_registry(setup.REGISTRY)


def _run_inputs(args: argparse.Namespace, registry: ModuleType) -> list[RunInput]:
    return setup.run_inputs(args.markers, marker_set=args.marker_set, character=args.character,
                            units=args.units, up=args.up, registry=registry,
                            skeleton=args.skeleton, static=args.static)


def _apply_demo(args: argparse.Namespace) -> None:
    if not args.demo:
        if not args.markers or not args.out:
            missing = [o for o, v in (("--markers", args.markers), ("--out", args.out)) if not v]
            raise PipelineError(f"{args.command} needs {' and '.join(missing)} (or --demo)")
        return
    demo = setup.demo()
    args.markers = args.markers or str(demo.markers)
    args.marker_set = args.marker_set or demo.marker_set
    args.character = args.character or demo.character
    args.out = args.out or str(demo.out)


def _prepare(args: argparse.Namespace) -> tuple[tuple[StageDef, ...], list[RunInput], Any]:
    _apply_demo(args)
    registry = _registry()
    stages = setup.registry_stages(registry)
    config = setup.load_run_config(args.config, args.overrides, stages)
    inputs = _run_inputs(args, registry)
    return setup.registry_stages(registry, inputs), inputs, config


# --- commands -------------------------------------------------------------------------------

def _cmd_run(args: argparse.Namespace) -> int:
    stages, inputs, config = _prepare(args)
    result = run_pipeline(inputs, config, out_dir=args.out, stages=stages,
                          cache_dir=args.cache, until=args.until, force=args.force,
                          progress=stage_progress)
    heads = headlines(stages, {s.name: s.report for s in result.stages})
    print(format_run_summary([(s.name, s.cache_hit, s.seconds) for s in result.stages], heads))
    print(f"\nwrote {result.out_dir}/ (run.lock.json, report.json"
          f"{', ...' if any(s.name.startswith('export') for s in result.stages) else ''})")
    for s in result.stages:
        if s.name in ("estimate", "calibrate"):
            for warning in estimate_warnings(s.report):
                print(f"marionette: warning: {warning}", file=sys.stderr)
    return 0


def _cmd_status(args: argparse.Namespace) -> int:
    stages, inputs, config = _prepare(args)
    rows = pipeline_status(inputs, config, out_dir=args.out, stages=stages,
                           cache_dir=args.cache, until=args.until, force=args.force)
    width = max((len(r.name) for r in rows), default=0)
    for r in rows:
        if r.fresh:
            print(f"{r.name:<{width}}  fresh  {r.key[:12]}")
        else:
            print(f"{r.name:<{width}}  stale  {r.key[:12]}  ({', '.join(r.reasons)})")
    return 0


def _png_bytes(image: Any, where: str) -> bytes:
    import cv2

    arr = np.asarray(image)
    if arr.dtype != np.uint8 or arr.ndim not in (2, 3) or \
            (arr.ndim == 3 and arr.shape[2] not in (1, 3, 4)):
        raise PipelineError(f"{where}: a debug picture must be a uint8 H x W or H x W x 3 "
                            f"array; got {arr.dtype} {arr.shape}")
    ok, buf = cv2.imencode(".png", arr)
    if not ok:
        raise PipelineError(f"{where}: OpenCV could not encode the picture")
    return bytes(buf)


def _cmd_show(args: argparse.Namespace) -> int:
    out = Path(args.out)
    lock_path = out / LOCK_NAME
    if not lock_path.is_file():
        raise PipelineError(f"{out}: no {LOCK_NAME}; run `marionette run --out {out}` first")
    lock = read_lock(lock_path)
    record = lock.stage(args.stage)
    if record is None:
        raise PipelineError(f"stage {args.stage!r} is not in {lock_path}; it has: "
                            f"{format_choices(s.name for s in lock.stages)}")
    cache = Cache(resolve_cache_dir(args.cache))
    entry, damaged = cache.lookup(record.name, record.key)
    if entry is None:
        why = f"is damaged ({damaged})" if damaged else "is not in the cache"
        raise CacheError(f"the result of {record.name} (key {record.key[:12]}) {why} at "
                         f"{cache.root}; run `marionette run` again")
    arrays, doc = entry.load_artifact()
    print(f"{record.name}  key {record.key}")
    print(f"entry   {entry.path}")
    print("report:")
    for line in json.dumps(dict(entry.report), indent=2, sort_keys=True).splitlines():
        print(f"  {line}")
    print("arrays:")
    for name in sorted(arrays):
        a = arrays[name]
        print(f"  {name:<24} {a.dtype!s:<10} {tuple(a.shape)}")
    if isinstance(doc, dict):
        print(f"document keys: {', '.join(sorted(doc)) or '(none)'}")
    files = entry.meta.get("files", {})
    if files:
        print("files:")
        for rel in sorted(files):
            print(f"  {rel}")

    stage = _registry_stage(record.name)
    if stage is not None and stage.debug_images is not None:
        output = load_output(stage, record.key, cache.root)
        images = stage.debug_images(output)
        folder = out / "debug" / stage.name
        for name, image in sorted(images.items()):
            safe = "".join(c if c.isalnum() or c in "_-" else "_" for c in str(name))
            data = _png_bytes(image, f"{stage.name} debug picture {name!r}")
            path = folder / f"{safe}.png"
            atomic_write(path, data)
            print(f"picture {path}")
    return 0


def _registry_stage(stage_name: str) -> StageDef | None:
    """The registry's definition of a stage; None without a registry (no pictures then)."""
    try:
        registry = _registry()
    except PipelineError:
        return None
    return next((s for s in setup.registry_stages(registry) if s.name == stage_name), None)


def _cmd_inspect(args: argparse.Namespace) -> int:
    from mocap.io.trial import format_summary, read_trial, summarize_trial

    path = Path(args.file)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    trial = read_trial(path, units=args.units, up=args.up)
    print(format_summary(summarize_trial(trial)))
    return 0


def _read_trial_file(path: Path, units: str | None, up: str | None) -> Any:
    from mocap.io.trial import read_trial

    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    return read_trial(path, units=units, up=up)


def _cmd_markers_draft(args: argparse.Namespace) -> int:
    from mocap.draft import draft_marker_set, format_draft

    trial = _read_trial_file(Path(args.trial), args.units, args.up)
    static = _read_trial_file(Path(args.static), args.units, args.up) if args.static else None
    draft = draft_marker_set(trial, static, use_names=not args.no_names,
                             name=f"{Path(args.trial).stem}_draft", prefix=args.prefix)
    text = format_draft(draft)
    if not args.out:
        print(text, end="")
        return 0
    atomic_write(args.out, text.encode("utf-8"))
    review = sum(m.review for m in draft.markers)
    print(f"wrote {args.out}: {len(draft.markers)} markers on {len(draft.segments())} "
          f"segments, {review} to review, {len(draft.left_out)} left out; check it with "
          f"`marionette markers check {args.out} {args.trial}`")
    return 0


def _cmd_markers(args: argparse.Namespace) -> int:
    from mocap.marker_check import check_markers, format_check
    from mocap.markers import load_marker_set

    if args.markers_command == "draft":
        return _cmd_markers_draft(args)
    marker_set = load_marker_set(args.set)
    trial = _read_trial_file(Path(args.trial), args.units, args.up)
    static = _read_trial_file(Path(args.static), args.units, args.up) if args.static else None
    print(format_check(check_markers(marker_set, trial, static)))
    return 0


def _cmd_clean(args: argparse.Namespace) -> int:
    cache = Cache(resolve_cache_dir(args.cache))
    count = cache.clean(args.stage)
    what = f"{args.stage} entries" if args.stage else "entries"
    print(f"removed {count} {what} from {cache.root}")
    return 0


def _cmd_batch(args: argparse.Namespace) -> int:
    from pipeline import batch

    if args.subject and args.skeleton:
        raise PipelineError("--subject calibrates each subject's skeleton; --skeleton gives "
                            "one skeleton to every trial: give one of them")
    registry = _registry()
    stages = setup.registry_stages(registry)
    config = setup.load_run_config(
        args.config, args.overrides,
        setup.config_stages(registry) if args.subject else stages,
        defaults=BATCH_DEFAULTS)
    paths = batch.find_trials(args.markers)
    options = dict(registry=setup.registry_name(registry), config=config,
                   cache_dir=args.cache, marker_set=args.marker_set, units=args.units,
                   up=args.up, force=args.force)
    calibrations = batch.make_calibrations(paths, args.out, subject=args.subject,
                                           static=args.static, **options) \
        if args.subject else []
    tasks = batch.make_tasks(paths, args.out, stages=stages, character=args.character,
                             until=args.until, skeleton=args.skeleton,
                             static=None if args.subject else args.static,
                             calibrations=calibrations, **options)
    result = batch.run_batch(tasks, args.out, workers=args.workers, scheduler=args.scheduler,
                             calibrations=calibrations)
    print(batch.format_result(result))
    return batch.exit_status(result)


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from pipeline import batch

    registry = _registry()
    config = setup.load_run_config(args.config, args.overrides, setup.config_stages(registry))
    inputs = setup.calibrate_inputs(batch.find_trials(args.markers), marker_set=args.marker_set,
                                    units=args.units, up=args.up, registry=registry,
                                    static=args.static)
    stages = setup.calibrate_stages(registry, inputs)
    result = run_pipeline(inputs, config, out_dir=args.out, stages=stages,
                          cache_dir=args.cache, force=args.force, progress=stage_progress)
    heads = headlines(stages, {s.name: s.report for s in result.stages})
    print(format_run_summary([(s.name, s.cache_hit, s.seconds) for s in result.stages], heads))
    report = result.stages[0].report
    for row in report.get("trials", []) or []:
        rms = row.get("median_frame_rms_m")
        print(f"  {row.get('source')}: {row.get('frames')} frames, {row.get('fit_frames')} "
              f"fitted, residual {'?' if rms is None else f'{rms * 1e3:.1f}'} mm "
              "(median frame RMS of its fitted frames)")
    print(f"\nwrote {result.out_dir}/ (actor_skeleton.json, report.json, run.lock.json); use "
          f"it with `marionette run --skeleton {Path(result.out_dir) / 'actor_skeleton.json'}`")
    for warning in estimate_warnings(report):
        print(f"marionette: warning: {warning}", file=sys.stderr)
    return 0


COMMANDS = {"run": _cmd_run, "status": _cmd_status, "batch": _cmd_batch,
            "calibrate": _cmd_calibrate, "show": _cmd_show, "inspect": _cmd_inspect,
            "clean": _cmd_clean, "markers": _cmd_markers}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `marionette` console script; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2)
        return exc.code if isinstance(exc.code, int) else EXIT_USER_ERROR
    level = (logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)]
    logging.basicConfig(level=level, format="marionette: %(levelname)s: %(message)s")
    if args.verbose:
        logging.getLogger().setLevel(level)
    try:
        return COMMANDS[args.command](args)
    except MarionetteError as exc:
        print(f"marionette: error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("marionette: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `marionette inspect f.c3d | head`: the reader left, not an error
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
