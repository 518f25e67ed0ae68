"""``dpa-motion``'s entry point (and ``python -m dpa_edge``): the quick answers without torch, the rest by the CLI.

``dpa-motion --help`` and ``dpa-motion classes [--model DIR]`` import neither torch nor diffusers: the top-level
help is built from `dpa_edge.command_help`, which `dpa_edge.cli.build_parser` uses for its subcommands too, and
``classes`` reads the model folder's ``classes.json``. Any other command runs `dpa_edge.cli.main`.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from dpa_edge.command_help import COMMAND_HELP, DESCRIPTION, PROG
from dpa_edge.model.folder import CLASSES_FILE, DEFAULT_MODEL_DIR
from dpa_edge.options import add_model_option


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
    directory = DEFAULT_MODEL_DIR if directory is None else Path(directory)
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
