"""``dpa-motion``'s entry point: the quick answers without torch, everything else by `dpa_edge.cli`.

``dpa-motion --help`` and ``dpa-motion classes [--model DIR]`` import neither torch nor diffusers (they answer in a
fraction of a second, where importing them takes seconds): the top-level help is built from `COMMAND_HELP`, which
`dpa_edge.cli.build_parser` uses for its subcommands too, and ``classes`` reads the model folder's
``classes.json``. Any other command runs `dpa_edge.cli.main`.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from dpa_edge.options import add_model_option

PROG, DESCRIPTION = "dpa-motion", "Long-range motion transitions with M-DPA."
COMMAND_HELP = {
    "classes": "list the model's classes, one per line",
    "transition": "sample a source-to-target transition and save it",
    "calibrate": "measure the model's response per class pair for a pace (--method calibrated): writes "
                 "calibration.json",
    "compare": "compare the methods with one sampler and the same seeds (options: dpa-motion compare --help)",
    "train": "train a model (options: dpa-motion train --help)",
    "demo": "everyday-to-dance with M-DPA and Sine: video, plots, files, table",
    "view": "write one self-contained HTML page that plays motions side by side",
}
"""Every subcommand's one-line help, in the order ``dpa-motion --help`` lists them."""

SHIPPED_MODEL_DIR = Path(__file__).with_name("pretrained") / "default"  # `dpa_edge.pretrained.DEFAULT_MODEL_DIR`
CLASSES_FILE = "classes.json"  # `dpa_edge.train.CLASSES_FILE`


def top_parser() -> argparse.ArgumentParser:
    """The top-level parser with every subcommand named (their options are `dpa_edge.cli.build_parser`'s)."""
    parser = argparse.ArgumentParser(prog=PROG, description=DESCRIPTION)
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, text in COMMAND_HELP.items():
        commands.add_parser(name, help=text, add_help=False)
    return parser


def classes_parser() -> argparse.ArgumentParser:
    """``dpa-motion classes``'s parser."""
    parser = argparse.ArgumentParser(prog=f"{PROG} classes", description=COMMAND_HELP["classes"])
    add_model_option(parser)
    return parser


def read_classes(directory: Path | None) -> list[str]:
    """The class names of a model folder's ``classes.json`` (the shipped model's by default).

    Raises:
        ValueError: naming the folder or the file: missing, not JSON, or not a list of distinct names.
    """
    directory = SHIPPED_MODEL_DIR if directory is None else Path(directory)
    path = directory / CLASSES_FILE
    if not directory.is_dir():
        raise ValueError(f"model directory {str(directory)!r} does not exist")
    if not path.is_file():
        raise ValueError(f"{directory} is not a dpa_edge model directory: missing {CLASSES_FILE}")
    try:
        classes = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"{path}: not a JSON list of class names ({error})") from None
    if (not isinstance(classes, list) or not classes or not all(isinstance(c, str) for c in classes)
            or len(set(classes)) != len(classes)):
        raise ValueError(f"{path}: must list distinct class names, got {classes!r:.80}")
    return classes


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``dpa-motion`` with `argv` (default ``sys.argv[1:]``) and return the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv in (["-h"], ["--help"]):
        top_parser().print_help()
        return 0
    if argv[:1] == ["classes"]:
        try:
            args = classes_parser().parse_args(argv[1:])
            print("\n".join(read_classes(args.model)))
            return 0
        except SystemExit as exit_:  # --help, or a malformed option (printed already)
            return exit_.code if isinstance(exit_.code, int) else 1
        except ValueError as error:
            print(f"{PROG}: error: {error}", file=sys.stderr)
            return 2
    from dpa_edge.cli import main as full_main

    return full_main(argv)


if __name__ == "__main__":
    sys.exit(main())
