"""`dpa_edge.__main__`: ``dpa-motion --help`` and ``dpa-motion classes`` answer without importing torch or diffusers."""

import subprocess
import sys

import pytest

from dpa_edge import __main__ as launch
from dpa_edge import cli
from dpa_edge.model.folder import CLASSES_FILE
from dpa_edge.model.pretrained import DEFAULT_MODEL_DIR, load_pretrained

NO_HEAVY = ("import sys; from dpa_edge.__main__ import main; code = main({argv!r}); "
            "heavy = [m for m in ('torch', 'diffusers', 'matplotlib', 'numpy') if m in sys.modules]; "
            "assert not heavy, heavy; sys.exit(code)")


@pytest.mark.parametrize("argv", [["--help"], ["classes"], ["classes", "--help"]])
def test_the_quick_answers_import_no_torch(argv):
    done = subprocess.run([sys.executable, "-c", NO_HEAVY.format(argv=argv)], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip()


def test_the_top_level_help_is_the_full_parsers():
    assert launch.top_parser().format_help() == cli.build_parser().format_help()
    assert list(launch.COMMAND_HELP) == list(cli.build_parser()._subparsers._group_actions[0].choices)


def test_classes_are_the_loaders(capsys):
    assert launch.main(["classes"]) == 0
    assert capsys.readouterr().out.split() == list(load_pretrained(None).classes)
    assert launch.DEFAULT_MODEL_DIR is DEFAULT_MODEL_DIR and launch.CLASSES_FILE is CLASSES_FILE  # one layout


@pytest.mark.parametrize("content,message", [(None, "missing classes.json"), ("[1, 2", "not a JSON list"),
                                             ('["a", "a"]', "must list distinct class names")])
def test_a_bad_model_folder_is_named(tmp_path, capsys, content, message):
    if content is not None:
        (tmp_path / CLASSES_FILE).write_text(content)
    assert launch.main(["classes", "--model", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dpa-motion: error: ") and message in err and str(tmp_path) in err


def test_other_commands_run_the_full_cli(capsys, tmp_path):
    argv = ["view", "--out", str(tmp_path / "x.html"), str(tmp_path / "missing.npz")]
    code = launch.main(argv)
    launched = capsys.readouterr()
    assert (code, launched) == (cli.main(argv), capsys.readouterr())
    assert code == 2 and "missing.npz" in launched.err and not (tmp_path / "x.html").exists()
