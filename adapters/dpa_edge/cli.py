"""``dpa-motion``: the command line, argument parsing only; each command calls the library.

Commands: ``classes``, ``transition`` (`dpa_edge.transition`), ``calibrate`` (`dpa_edge.evaluation.calibration`),
``compare`` (`dpa_edge.evaluation.compare`), ``train`` (`dpa_edge.training.command`), ``demo`` (`dpa_edge.demo`) and
``view`` (`dpa_edge.io.viewer`). A mistake a person can make ends with a one-line message, exit code 2 and no
output file.
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import torch

from dpa_edge.command_help import COMMAND_HELP, DESCRIPTION, PROG
from dpa_edge.demo import run_demo
from dpa_edge.evaluation.calibration import DEFAULT_GRID, DEFAULT_SAMPLES, calibrate_model, calibration_path
from dpa_edge.evaluation.inputs import model_instrument
from dpa_edge.evaluation.instruments import DEFAULT_CLASSIFIER_DIR, load_classifier
from dpa_edge.generation.continuation import CLIP_EXTENSIONS, read_clip
from dpa_edge.generation.methods import DEFAULT_GUIDANCE_SCALE, METHODS, PACE_METHODS, make_guidance
from dpa_edge.generation.methods import check_method as _check_method_name
from dpa_edge.generation.sampler import DEFAULT_STITCHING
from dpa_edge.generation.waypoints import TIMELINE_EXAMPLE, format_timeline, parse_timeline
from dpa_edge.io.export import SUPPORTED_EXTENSIONS, check_extension, mp4_available
from dpa_edge.io.save import write_transition
from dpa_edge.io.viewer import write_viewer
from dpa_edge.model.compile import UnsupportedDtype, resolve_dtype
from dpa_edge.model.folder import DEFAULT_MODEL_DIR
from dpa_edge.options import add_data_options, add_model_option, add_quiet_option, add_seed_option, add_speed_options
from dpa_edge.transition import (
    DEFAULT_SEGMENTS,
    DEFAULT_STEPS,
    TRANSITION_METHODS,
    Transition,
    UsageError,
    check_counts,
    check_method,
    check_stream,
    class_id,
    generate_transition,
    load_motion_model,
    resolve_segments,
    timeline_arg,
)
from dpa_guidance.pace import DEFAULT_PROFILE, PROFILES, check_response_grid, parse_profile
from dpa_guidance.stitching import STITCHINGS

__all__ = [  # with the library names the command line's users and tests read here
    "METHODS",
    "Transition",
    "UsageError",
    "build_parser",
    "check_method",
    "class_id",
    "generate_transition",
    "load_motion_model",
    "main",
    "make_guidance",
    "format_timeline",
    "mp4_available",
    "parse_timeline",
    "resolve_segments",
    "timeline_arg",
    "write_transition",
]

DELEGATED = {"compare": "dpa_edge.evaluation.compare", "train": "dpa_edge.training.command"}
"""Subcommands whose parser and main live in another module, imported only when used."""



# ---------------------------------------------------------------------------------------------- commands


def _cmd_classes(args: argparse.Namespace) -> int:
    """Print the model's class names, one per line."""
    print("\n".join(load_motion_model(args.model).classes))
    return 0


def _cmd_transition(args: argparse.Namespace) -> int:
    """Sample one transition and save it to ``--out``."""
    out = Path(args.out)
    try:
        check_extension(out)
    except ValueError as error:
        raise UsageError(str(error)) from None
    try:  # refuse an unknown method, profile, layout or clip before loading anything
        _check_method_name(args.method, TRANSITION_METHODS)
        profile = None if args.profile is None else parse_profile(args.profile)
    except ValueError as error:
        raise UsageError(str(error)) from None
    if profile is not None and args.method not in PACE_METHODS:
        raise UsageError(f"--profile sets the pace of --method {PACE_METHODS[0]}, not of --method {args.method}")
    timeline = None if args.timeline is None else timeline_arg(args.timeline, args.segments)
    check_counts(resolve_segments(args.source, args.target, timeline, args.segments), args.steps)
    check_stream(args.stream, args.commit, args.continue_from is not None)
    try:  # a missing, unsupported or malformed clip (MotionFileError): the message names the file
        clip = None if args.continue_from is None else read_clip(args.continue_from)
    except (OSError, ValueError) as error:
        raise UsageError(str(error)) from None
    dtype = speed_dtype(args.dtype)
    motion_model = load_motion_model(args.model)
    transition = generate_transition(
        motion_model, args.source, args.target, args.method, args.segments, args.steps, args.seed,
        args.guidance_scale, args.lam, progress=not args.quiet, timeline=timeline, continue_from=clip,
        stitching=args.stitching, window_segments=args.stream, commit_segments=args.commit,
        trust_region=args.trust_region, profile=profile, compiled=args.compile, dtype=dtype,
    )  # fmt: skip
    written = write_transition(out, transition, progress=not args.quiet)
    if not args.quiet:
        layout = (f"{transition.source} -> {transition.target}" if transition.timeline is None
                  else format_timeline(transition.timeline))
        continued = f", the first {transition.known_frames} from {transition.continued_from}" if clip else ""
        streamed = f", streamed in windows of {args.stream} segments" if args.stream else ""
        print(f"wrote {written} ({transition.motion.num_frames} frames{continued}{streamed}, {transition.method}, "
              f"{layout}, {transition.wall_time:.1f} s sampling)")  # fmt: skip
    return 0


def speed_dtype(name: str, device: str = "cpu") -> torch.dtype | None:
    """``--dtype``'s autocast dtype on `device` (`dpa_edge.model.compile.resolve_dtype`), its refusal a `UsageError`."""
    try:
        return resolve_dtype(name, device)
    except UnsupportedDtype as error:
        raise UsageError(str(error)) from None


def _cmd_calibrate(args: argparse.Namespace) -> int:
    """Measure the model's response per class pair (`dpa_edge.evaluation.calibration.calibrate_model`) and save it."""
    out = calibration_path(DEFAULT_MODEL_DIR if args.model is None else args.model) if args.out is None \
        else Path(args.out)  # fmt: skip
    if not out.parent.is_dir():
        raise UsageError(f"--out {str(out)!r}: the folder {str(out.parent)!r} does not exist")
    if args.samples < 1 or args.steps < 1:
        raise UsageError(f"--samples and --steps must be at least 1, got {args.samples} and {args.steps}")
    motion_model = load_motion_model(args.model)
    classes = None if args.classes is None else [name.strip() for name in args.classes.split(",")]
    for name in classes or ():
        class_id(motion_model, name)
    if classes is not None and len(set(classes)) < 2:
        raise UsageError(f"--classes needs at least 2 different classes, got {args.classes!r}")
    shipped = load_classifier(DEFAULT_CLASSIFIER_DIR) if args.classifier is None else None
    if shipped is not None and set(classes or motion_model.classes) <= set(shipped.classes):
        classifier, folder = shipped, DEFAULT_CLASSIFIER_DIR
    elif args.classifier is None:  # compare's instrument for the model: trained on its own data, cached
        try:
            instrument = model_instrument(motion_model, args.aist_dir, args.amass_dir, args.humanml3d_index,
                                          report=None if args.quiet else print)
        except (ValueError, OSError) as error:
            raise UsageError(str(error)) from None
        classifier, folder = instrument.classifier, instrument.folder or DEFAULT_CLASSIFIER_DIR
    else:
        folder = args.classifier
        if not (Path(folder) / "config.json").is_file():
            raise UsageError(f"--classifier {str(folder)!r} holds no classifier (no config.json); the shipped "
                             f"instrument is {DEFAULT_CLASSIFIER_DIR}")
        try:
            classifier = load_classifier(folder)
        except Exception as error:  # a corrupt folder fails in many ways (JSON, safetensors, shapes): name it
            raise UsageError(f"cannot load the classifier in {str(folder)!r}: {error}") from error
    command = "dpa-motion " + " ".join(sys.argv[1:]) if Path(sys.argv[0]).name == "dpa-motion" else None
    try:
        calibration = calibrate_model(motion_model, classifier, folder, args.grid, args.samples, args.seed, args.steps,
                                      classes=classes, command=command, say=None if args.quiet else print)
    except ValueError as error:
        raise UsageError(str(error)) from None
    calibration.save(out)
    if not args.quiet:
        cost = calibration.metadata["cost"]
        print(f"wrote {out} ({len(calibration.pairs)} pairs x {len(calibration.weights)} weights x {args.samples} "
              f"samples, {cost['wall_time_s']:.0f} s on {cost['device']} with {cost['torch_threads']} threads)")
    return 0


def _grid(text: str) -> tuple[float, ...]:
    """Parse ``--grid``: comma-separated weights from 0 to 1, increasing."""
    try:
        return check_response_grid(float(value) for value in text.split(","))
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error).replace("could not convert string to float", "not a number")) \
            from None  # fmt: skip


def _cmd_demo(args: argparse.Namespace) -> int:
    """The demo (`run_demo`)."""
    run_demo(Path(args.out), quick=args.quick, model=args.model, seed=args.seed, quiet=args.quiet)
    return 0


def _delegate(command: str, argv: Sequence[str]) -> int:
    """Run a subcommand whose parser and main live in another module, imported now."""
    module_name = DELEGATED[command]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        if error.name == module_name:
            missing = f"`dpa-motion {command}` is not available in this installation ({module_name} is missing)"
            raise UsageError(missing) from None
        raise UsageError(
            f"`dpa-motion {command}` needs the package {error.name!r}: pip install 'dpa-guidance[motion]'"
        ) from error
    return int(module.main(list(argv)) or 0)


def _guidance_scale(text: str) -> float | str:
    """Parse ``--guidance-scale``: a number, or ``edge_ramp``."""
    if text == "edge_ramp":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number or 'edge_ramp', got {text!r}") from None


def _finite_float(text: str) -> float:
    """Parse a number, refusing NaN and infinities (which ``float`` accepts)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def _cmd_view(args: argparse.Namespace) -> int:
    """Write the HTML page that plays the ``FILE.npz`` motions side by side (`dpa_edge.io.viewer`) to ``--out``."""
    if not args.files:
        raise UsageError("give at least one motion to view: dpa-motion view FILE.npz [FILE.npz ...] --out view.html")
    try:
        written = write_viewer(args.files, args.out, titles=args.title)
    except (FileNotFoundError, ValueError) as error:
        raise UsageError(str(error)) from None
    if not args.quiet:
        print(f"wrote {written} ({len(args.files)} motion{'s' if len(args.files) > 1 else ''}, "
              f"{written.stat().st_size / 1e3:.0f} kB; open it in a browser)")  # fmt: skip
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The ``dpa-motion`` argument parser."""
    parser = argparse.ArgumentParser(prog=PROG, description=DESCRIPTION)
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    classes = commands.add_parser("classes", help=COMMAND_HELP["classes"])
    add_model_option(classes)
    classes.set_defaults(run=_cmd_classes)

    transition = commands.add_parser("transition", help=COMMAND_HELP["transition"])
    transition.add_argument("--source", help="class the motion starts in")
    transition.add_argument("--target", help="class the motion ends in")
    transition.add_argument("--timeline", help=f"instead of --source/--target, classes at segments: CLASS:SEGMENT,... "
                                               f"from segment 0, increasing (e.g. {TIMELINE_EXAMPLE}), or "
                                               "CLASS,CLASS,... evenly spaced over --segments")
    transition.add_argument("--segments", type=int, help=f"segments K (default {DEFAULT_SEGMENTS}; with --timeline "
                                                         "its last segment + 1)")
    transition.add_argument("--continue-from", metavar="CLIP",
                            help=f"continue this motion ({', '.join(CLIP_EXTENSIONS)}): the output starts with its "
                                 "last frames")  # fmt: skip
    transition.add_argument("--method", default="mdpa",
                            help=f"one of {', '.join(TRANSITION_METHODS)} (default %(default)s; calibrated: the pace "
                                 "of --profile, from the model's calibration.json)")
    transition.add_argument("--profile", metavar="P",
                            help=f"with --method calibrated: the perceived progress over the segments, "
                                 f"{' or '.join(PROFILES)} (default {DEFAULT_PROFILE}) or values from 0 to 1, "
                                 "non-decreasing (e.g. 0,0.1,0.5,0.9,1)")
    transition.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="denoising steps (default %(default)s)")
    add_seed_option(transition)
    transition.add_argument("--guidance-scale", type=_guidance_scale, default=DEFAULT_GUIDANCE_SCALE,
                            help="CFG weight, or edge_ramp (default %(default)s)")  # fmt: skip
    transition.add_argument("--lam", type=float, help="weight of the overlap cost (default: the evaluation's)")
    transition.add_argument("--trust-region", type=_finite_float, metavar="R",
                            help="M-DPA's radius around the ramp (default: the evaluation's, 0.2; <= 0: none); "
                                 "0.2 keeps long or streamed transitions ramp-like")
    transition.add_argument("--stitching", choices=STITCHINGS, default=DEFAULT_STITCHING,
                            help="how the segments' predictions join on their overlaps (default %(default)s: no jolt "
                                 "at the seams; copy: EDGE's, segment k's tail overwrites k+1's head; average)")
    transition.add_argument("--stream", type=int, metavar="W",
                            help="generate window by window, W segments at a time (memory and time per segment of "
                                 "one window, for long sequences); the output has no per-step energy records")
    transition.add_argument("--commit", type=int, metavar="C",
                            help="with --stream: segments kept per window, 1 .. W - 1 (default W - 1: one segment "
                                 "of look-ahead, the fastest; smaller looks further ahead and costs W / C)")
    add_model_option(transition)
    add_speed_options(transition)
    add_quiet_option(transition)
    transition.add_argument("--out", required=True, help=f"output file: {', '.join(SUPPORTED_EXTENSIONS)}")
    transition.set_defaults(run=_cmd_transition)

    calibrate = commands.add_parser("calibrate", help=COMMAND_HELP["calibrate"])
    add_model_option(calibrate)
    calibrate.add_argument("--out", type=Path, help="the file to write (default: calibration.json in the model "
                                                    "folder, where --method calibrated reads it)")
    calibrate.add_argument("--grid", type=_grid, default=DEFAULT_GRID, metavar="W,W,...",
                           help="the fixed weights, from 0 to 1, increasing (default "
                                f"{','.join(f'{w:g}' for w in DEFAULT_GRID)})")
    calibrate.add_argument("--samples", type=int, default=DEFAULT_SAMPLES,
                           help="segments per pair and weight (default %(default)s)")
    calibrate.add_argument("--steps", type=int, default=DEFAULT_STEPS,
                           help="denoising steps (default %(default)s, as transition's)")
    calibrate.add_argument("--classes", metavar="CLASS,CLASS,...",
                           help="calibrate the ordered pairs of these classes only (default: all the model's)")
    calibrate.add_argument("--classifier", type=Path, metavar="DIR",
                           help="the instrument (default: the shipped full-window classifier, "
                                "dpa_edge/pretrained/classifier, where it knows the classes, else compare's for the "
                                "model: cached in its folder, trained there on its own data if missing)")
    add_data_options(calibrate)
    add_seed_option(calibrate)
    add_quiet_option(calibrate)
    calibrate.set_defaults(run=_cmd_calibrate)

    for command in DELEGATED:
        commands.add_parser(command, add_help=False, help=COMMAND_HELP[command])

    demo = commands.add_parser("demo", help=COMMAND_HELP["demo"])
    demo.add_argument("--out", default="demo_output", help="output directory (default %(default)s)")
    demo.add_argument("--quick", action="store_true", help="fewer steps and segments (for CI)")
    add_model_option(demo)
    add_seed_option(demo)
    add_quiet_option(demo, "no progress bars (the table and the list of files are still printed)")
    demo.set_defaults(run=_cmd_demo)

    view = commands.add_parser("view", help=COMMAND_HELP["view"])
    view.add_argument("files", nargs="*", metavar="FILE", help="motions written by `dpa-motion transition` (.npz)")
    view.add_argument("--out", required=True, help="the page to write (.html; no network needed to open it)")
    view.add_argument("--title", action="append", help="a motion's headline, once per FILE in order "
                                                       "(default: its method)")  # fmt: skip
    view.add_argument("--quiet", action="store_true", help="no message")
    view.set_defaults(run=_cmd_view)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``dpa-motion`` with `argv` (default ``sys.argv[1:]``) and return the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] in DELEGATED:
            return _delegate(argv[0], argv[1:])
        args = build_parser().parse_args(argv)
        return args.run(args)
    except SystemExit as exit_:  # argparse: --help, or a malformed option (its message is printed already)
        return exit_.code if isinstance(exit_.code, int) else 1
    except (UsageError, ValueError, OSError) as error:
        print(f"dpa-motion: error: {error}", file=sys.stderr)
        return 2 if isinstance(error, UsageError) else 1
    except KeyboardInterrupt:
        print("dpa-motion: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
