"""The distribution ships every package of the source tree and the files they read at run time."""

from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # Python 3.11+
ROOT = Path(__file__).resolve().parents[1]
SETUP = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def source_packages() -> set[str]:
    found = set()
    for name, folder in SETUP["package-dir"].items():
        for init in (ROOT / folder).rglob("__init__.py"):
            found.add(".".join([name, *init.parent.relative_to(ROOT / folder).parts]))
    return found


def test_every_package_is_listed():
    assert source_packages() == set(SETUP["packages"])


def test_the_files_read_at_run_time_are_package_data():
    patterns = SETUP["package-data"]["dpa_edge"]
    folder = ROOT / SETUP["package-dir"]["dpa_edge"]
    for needed in ("io/viewer.js", "data/embedded.npz", "pretrained/default/config.json"):
        assert (folder / needed).is_file() and any((folder / needed).match(p) or Path(needed).match(p)
                                                   for p in patterns), needed
