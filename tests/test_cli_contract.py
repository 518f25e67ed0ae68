"""The command line's contract: its commands and options, `compare`'s JSON keys and `transition`'s files.

Recorded once from the code (``tests/data/cli_contract.json``) and compared on every run, so a restructuring that
drops or renames a command, an option, a JSON key or a field of an output file fails here (new ones are allowed).
The run is tiny (3 segments, 2-3 steps, 4 clips); the values of the motion are pinned too, to the golden test's
tolerance. After a change that is meant to change the contract, regenerate the record (and say why in the commit):

    .venv/bin/python tests/test_cli_contract.py --write
"""

import io
import json
import pickle
import re
import struct
import sys
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest
import torch

from dpa_edge.cli import main

RECORD = Path(__file__).parent / "data" / "cli_contract.json"
COMMANDS = ("classes", "transition", "calibrate", "compare", "train", "demo", "view")
TRANSITION = ["transition", "--source", "everyday", "--target", "dance", "--segments", "3", "--steps", "3",
              "--seed", "1", "--quiet"]
TIMELINE = ["transition", "--timeline", "everyday:0,dance:1,martial:2", "--steps", "2", "--quiet"]
COMPARE = ["compare", "--num-clips", "4", "--segments", "3", "--steps", "2", "--target", "dance", "--timeline",
           "everyday,dance,martial", "--continuation", "--paced", "fast", "--pace-tuning-sequences", "2", "--quiet",
           "--threads", "1"]


def options(command: str) -> list[str]:
    """The long options that ``dpa-motion COMMAND --help`` lists."""
    text = io.StringIO()
    with redirect_stdout(text):
        assert main([command, "--help"]) == 0
    return sorted(set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", text.getvalue())))


def key_paths(value: object, prefix: str = "") -> set[str]:
    """Every key path of a JSON value: ``a.b`` for dicts, ``a[]`` for the items of a list (merged)."""
    if isinstance(value, dict):
        return {prefix} | set().union(*(key_paths(v, f"{prefix}.{k}" if prefix else k) for k, v in value.items()))
    if isinstance(value, list) and value and isinstance(value[0], (dict, list)):
        return set().union(*(key_paths(v, f"{prefix}[]") for v in value))
    return {prefix}


def npz_fields(path: Path) -> dict[str, list]:
    """Each array of a ``.npz``: [dtype, shape] (a string's dtype as ``"str"``: its width follows its text)."""
    with np.load(path) as data:
        return {name: ["str" if data[name].dtype.kind == "U" else str(data[name].dtype), list(data[name].shape)]
                for name in sorted(data.files)}


def glb_fields(path: Path) -> dict[str, object]:
    """The glTF document's top-level keys, node count and animation channels of a ``.glb``."""
    blob = path.read_bytes()
    length, kind = struct.unpack_from("<I4s", blob, 12)
    assert kind == b"JSON"
    document = json.loads(blob[20:20 + length])
    return {"keys": sorted(document), "nodes": len(document["nodes"]),
            "channels": [len(a["channels"]) for a in document["animations"]]}


def bvh_fields(path: Path) -> dict[str, object]:
    """A ``.bvh``'s joint names and frame count."""
    text = path.read_text()
    return {"joints": re.findall(r"(?:ROOT|JOINT) (\S+)", text), "frames": int(re.search(r"Frames: (\d+)", text)[1])}


def pkl_fields(path: Path) -> dict[str, list]:
    """Each entry of a ``.pkl``: its shape (or [] for a scalar)."""
    with path.open("rb") as handle:
        data = pickle.load(handle)
    return {name: list(np.shape(value)) for name, value in sorted(data.items())}


def run(argv: list[str]) -> None:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        assert main(argv) == 0, argv
    finally:
        torch.set_num_threads(threads)


def transition_record(folder: Path) -> dict[str, object]:
    """The files of a tiny transition (each format) and of a timeline continuing it, with the motion's numbers."""
    record: dict[str, object] = {}
    for extension, read in ((".npz", npz_fields), (".glb", glb_fields), (".bvh", bvh_fields), (".pkl", pkl_fields)):
        run([*TRANSITION, "--out", str(folder / f"walk{extension}")])
        record[extension] = read(folder / f"walk{extension}")
    run([*TIMELINE, "--continue-from", str(folder / "walk.npz"), "--out", str(folder / "tour.npz")])
    record["timeline.npz"] = npz_fields(folder / "tour.npz")
    with np.load(folder / "walk.npz") as data:
        features = data["features"].astype(np.float64)
        record["values"] = {"sum": float(features.sum()), "abs_sum": float(np.abs(features).sum()),
                            "weights": data["weights"][-1].astype(np.float64).tolist()}
    return record


def compare_keys(folder: Path) -> list[str]:
    """The key paths of a tiny ``compare --json`` run (every row kind: methods, timeline, continuation, paced)."""
    run([*COMPARE, "--json", str(folder / "compare.json")])
    return sorted(key_paths(json.loads((folder / "compare.json").read_text())))


def record(folder: Path) -> dict[str, object]:
    return {"options": {command: options(command) for command in COMMANDS},
            "transition": transition_record(folder), "compare": compare_keys(folder)}


@pytest.fixture(scope="module")
def saved():
    return json.loads(RECORD.read_text())


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_keeps_its_options(command, saved):
    assert sorted(set(saved["options"][command]) - set(options(command))) == []


def test_transition_writes_the_same_files_and_motion(tmp_path, saved):
    now = transition_record(tmp_path)
    for name in (".npz", ".glb", ".bvh", ".pkl", "timeline.npz"):
        if isinstance(saved["transition"][name], dict) and name.endswith(("npz", "pkl")):
            kept = {key: now[name].get(key) for key in saved["transition"][name]}
            assert kept == saved["transition"][name], name  # every recorded field, its dtype and shape
        else:
            assert now[name] == saved["transition"][name], name
    values, before = now["values"], saved["transition"]["values"]
    for key in ("sum", "abs_sum"):
        assert values[key] == pytest.approx(before[key], rel=1e-4, abs=1e-4), key
    np.testing.assert_allclose(values["weights"], before["weights"], rtol=1e-5, atol=1e-5)


def test_compare_writes_the_same_json_keys(tmp_path, saved):
    assert sorted(set(saved["compare"]) - set(compare_keys(tmp_path))) == []


if __name__ == "__main__" and "--write" in sys.argv:
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        RECORD.write_text(json.dumps(record(Path(folder)), indent=1) + "\n")
    print(f"wrote {RECORD}")
