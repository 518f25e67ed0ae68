"""Every file reader refuses a malformed file with `MotionFileError` naming it, and never raises anything else.

Fuzzed: valid files written the way the project writes them (`dpa_edge.io.export`'s npz / pkl / bvh, an AIST++
pkl, an AMASS npz, HumanML3D's index.csv, an EDGE checkpoint, a model folder), then truncated, byte-flipped,
line-shuffled, given absurd counts or rewritten with broken arrays. Each reader must either return a valid
result or raise `MotionFileError` whose message holds the file's path. Explicit tests name each case; the CLI
turns them into one line on stderr, exit code 2, and no output file.
"""

import io
import json
import logging
import math
import os
import pickle
import sys
import time
import tracemalloc
import types
import zipfile

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from safetensors.torch import load_file, save_file
from test_edge_checkpoint import TINY, _normalizer_init, _scaler_init, _write_edge_checkpoint
from test_edge_export import make_tiny_model_dir

from dpa_edge import cli
from dpa_edge.data import loaders
from dpa_edge.data.bvh import read_bvh
from dpa_edge.generation.continuation import read_clip
from dpa_edge.io.export import bvh_text, write_npz, write_pkl
from dpa_edge.io.readers import MotionFileError
from dpa_edge.model.assembly import AssembledMotion
from dpa_edge.model.checkpoint import load_edge_checkpoint
from dpa_edge.model.network import DanceDecoder
from dpa_edge.model.pretrained import load_pretrained
from dpa_edge.model.rotations import axis_angle_to_matrix
from dpa_edge.model.skeleton import forward_kinematics

EXAMPLES = int(os.environ.get("DPA_FUZZ_EXAMPLES", "30"))  # raise it for a longer search
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None)
SLOW_FUZZ = settings(max_examples=max(EXAMPLES * 2 // 5, 1), deadline=None, database=None)  # readers building a model

AIST_NAME = "gBR_sBM_cAll_d04_mBR0_ch01.pkl"
FRAMES = 8


# ------------------------------------------------------------------------------------------ valid files


def _motion(frames=FRAMES, joints=22, seed=0):
    g = torch.Generator().manual_seed(seed)
    rotations = axis_angle_to_matrix(torch.cumsum(0.1 * torch.randn(frames, joints, 3, generator=g), dim=0))
    root = torch.stack([torch.linspace(0, 0.5, frames), torch.zeros(frames), torch.full((frames,), 0.9)], dim=-1)
    return AssembledMotion(torch.zeros(frames, 1), rotations, root, forward_kinematics(rotations, root))


def _aist(frames=2 * FRAMES, seed=0):
    rng = np.random.default_rng(seed)
    return {"smpl_poses": rng.normal(scale=0.3, size=(frames, 72)), "smpl_trans": rng.normal(size=(frames, 3)) * 2.0,
            "smpl_scaling": np.array([2.0]), "smpl_loss": 0.5}  # fmt: skip


def _amass(frames=4 * FRAMES, width=156, seed=0):
    rng = np.random.default_rng(seed)
    return {"poses": rng.normal(scale=0.3, size=(frames, width)), "trans": rng.normal(size=(frames, 3)),
            "mocap_framerate": np.array(120.0), "gender": np.array("female")}  # fmt: skip


INDEX = ("source_path,start_frame,end_frame,new_name\n"
         "./pose_data/CMU/01/01_01_poses.npy,0,20,000001.npy\n"
         "./pose_data/humanact12/humanact12/P01G01R01F0069T0143A0102.npy,0,40,000002.npy\n"
         "./pose_data/MPI_HDM05/dg/HDM_dg_01_poses.npy,10,50,000003.npy\n")  # fmt: skip


class Files(dict):
    """File contents by name, shown short in Hypothesis's reports."""

    def __repr__(self):
        return f"<{len(self)} valid files>"


@pytest.fixture(scope="module")
def valid(tmp_path_factory):
    """The bytes of one valid file per reader, by file name."""
    folder = tmp_path_factory.mktemp("valid")
    motion = _motion()
    write_npz(folder / "clip.npz", motion, {"method": "mdpa", "weights": torch.rand(3, 2)})
    write_pkl(folder / "clip.pkl", motion)
    (folder / "clip.bvh").write_text(bvh_text(motion))
    (folder / AIST_NAME).write_bytes(pickle.dumps(_aist(), protocol=4))
    np.savez(folder / "s1_poses.npz", **_amass())
    (folder / "index.csv").write_text(INDEX)
    return Files({path.name: path.read_bytes() for path in folder.iterdir()})


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A folder the fuzzed files are written to, one example after the other."""
    return tmp_path_factory.mktemp("fuzzed")


def _write(folder, name, data):
    path = folder / name
    path.write_bytes(data)
    return path


# ------------------------------------------------------------------------------------------ what is valid


def _finite(*tensors):
    return all(bool(torch.isfinite(t).all()) for t in tensors)


def _valid_clip(clip):
    frames = clip.num_frames
    assert clip.rotations.dim() == 4 and clip.rotations.shape[1] in (22, 24) and clip.rotations.shape[2:] == (3, 3)
    assert clip.root.shape == (frames, 3) and frames >= 2 and _finite(clip.rotations, clip.root)


def _valid_motion_clip(clip):
    assert clip.num_frames >= 1 and clip.local_rotations.shape[1:] == (22, 3, 3)
    assert _finite(clip.local_rotations, clip.root_positions)


def _valid_source_motion(motion):
    assert motion.num_frames >= 1 and _finite(motion.local_rotations, motion.root_positions, motion.frame_times)


def _valid_index(rows):
    assert all(isinstance(r["start_frame"], int) and isinstance(r["end_frame"], int) for r in rows)
    assert not any("humanact12" in r["source_path"] for r in rows)


def reads_or_refuses(read, path, check):
    """`read(path)` is valid (`check`) or a MotionFileError naming `path`; any other exception fails the test."""
    try:
        result = read(path)
    except MotionFileError as error:
        assert str(error).startswith(f"{path}") and "\n" not in str(error), str(error)
        return None
    check(result)
    return result


# ------------------------------------------------------------------------------------------ mutations


@st.composite
def corrupted(draw, data):
    """`data` truncated at a random length, with 1-8 random bytes flipped, or both."""
    out = bytearray(data)
    kind = draw(st.sampled_from(["truncate", "flip", "both"]))
    if kind != "truncate":
        for _ in range(draw(st.integers(1, 8))):
            out[draw(st.integers(0, len(out) - 1))] ^= draw(st.integers(1, 255))
    if kind != "flip":
        out = out[: draw(st.integers(0, len(out) - 1))]
    return bytes(out)


BAD_VALUES = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf, "huge": 1e300}


@st.composite
def broken_arrays(draw, arrays):
    """`arrays` with one entry dropped, emptied, reshaped, retyped, or holding NaN / inf / 1e300."""
    arrays = dict(arrays)
    key = draw(st.sampled_from(sorted(arrays)))
    how = draw(st.sampled_from([*BAD_VALUES, "drop", "no frames", "flatten", "extra axis", "text", "scalar",
                                "one frame", "list"]))  # fmt: skip
    value = np.array(arrays[key])
    if how in BAD_VALUES:
        if value.dtype.kind != "f" or not value.size:
            return arrays
        flat = value.astype(np.float64).reshape(-1)
        flat[draw(st.integers(0, flat.size - 1))] = BAD_VALUES[how]
        value = flat.reshape(value.shape)
    elif how == "drop":
        del arrays[key]
        return arrays
    else:
        value = {"no frames": lambda v: v[:0] if v.ndim else v, "flatten": lambda v: v.reshape(-1),
                 "extra axis": lambda v: v[None], "text": lambda v: np.array("seven"),
                 "scalar": lambda v: np.asarray(3.0), "one frame": lambda v: v[:1] if v.ndim else v,
                 "list": lambda v: v.tolist()}[how](value)  # fmt: skip
    arrays[key] = value
    return arrays


def _npz_bytes(arrays):
    buffer = io.BytesIO()
    np.savez(buffer, **{k: np.asarray(v) for k, v in arrays.items()})
    return buffer.getvalue()


@st.composite
def bvh_variants(draw, text):
    """A BVH with lines shuffled, dropped or repeated, an absurd 'Frames:' or 'Frame Time:', or a bad value."""
    lines = text.splitlines()
    kind = draw(st.sampled_from(["shuffle", "drop", "repeat", "frames", "frame time", "value"]))
    if kind == "shuffle":
        start = draw(st.integers(0, len(lines) - 2))
        stop = draw(st.integers(start + 2, min(len(lines), start + 12)))
        lines[start:stop] = draw(st.permutations(lines[start:stop]))
    elif kind in ("drop", "repeat"):
        at = draw(st.integers(0, len(lines) - 1))
        lines[at:at + 1] = [] if kind == "drop" else [lines[at]] * draw(st.integers(2, 5))
    elif kind in ("frames", "frame time"):
        at = next(i for i, line in enumerate(lines) if line.startswith("Frames:" if kind == "frames" else "Frame Time"))
        numbers = (st.integers(-3, 10**12) if kind == "frames" else
                   st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([1e-300, 1e300, 1e3]))
        value = draw(numbers | st.sampled_from(["", "abc", "1e9", "0x10"]))
        lines[at] = ("Frames: " if kind == "frames" else "Frame Time: ") + str(value)
    else:
        first = next(i for i, line in enumerate(lines) if line.startswith("Frame Time")) + 1
        at = draw(st.integers(first, len(lines) - 1))
        words = lines[at].split()
        words[draw(st.integers(0, len(words) - 1))] = draw(st.sampled_from(["nan", "inf", "-inf", "1e308", "x", ""]))
        lines[at] = " ".join(words)
    return ("\n".join(lines) + "\n").encode()


# ------------------------------------------------------------------------------------------ fuzz: motion clips


@FUZZ
@given(data=st.data())
def test_fuzzed_npz_clip(valid, work, data):
    path = _write(work, "clip.npz", data.draw(corrupted(valid["clip.npz"])))
    reads_or_refuses(read_clip, path, _valid_clip)


@FUZZ
@given(data=st.data())
def test_npz_clip_with_broken_arrays(valid, work, data):
    with np.load(io.BytesIO(valid["clip.npz"])) as archive:
        arrays = {key: archive[key] for key in archive.files}
    path = _write(work, "arrays.npz", _npz_bytes(data.draw(broken_arrays(arrays))))
    reads_or_refuses(read_clip, path, _valid_clip)


@FUZZ
@given(data=st.data())
def test_fuzzed_pkl_clips(valid, work, data):
    name = data.draw(st.sampled_from(["clip.pkl", AIST_NAME]))
    path = _write(work, name, data.draw(corrupted(valid[name])))
    reads_or_refuses(read_clip, path, _valid_clip)
    if name == AIST_NAME:
        reads_or_refuses(loaders.load_aist_motion, path, _valid_motion_clip)


@FUZZ
@given(data=st.data())
def test_pkl_with_broken_arrays(work, data):
    path = _write(work, AIST_NAME, pickle.dumps(data.draw(broken_arrays(_aist())), protocol=4))
    reads_or_refuses(loaders.load_aist_motion, path, _valid_motion_clip)
    reads_or_refuses(read_clip, path, _valid_clip)


@FUZZ
@given(data=st.data())
def test_fuzzed_bvh(valid, work, data):
    text = valid["clip.bvh"].decode()
    mutated = data.draw(bvh_variants(text) | corrupted(valid["clip.bvh"]))
    path = _write(work, "clip.bvh", mutated)
    reads_or_refuses(read_clip, path, _valid_clip)
    reads_or_refuses(read_bvh, path, _valid_source_motion)


# ------------------------------------------------------------------------------------------ fuzz: data sets


@FUZZ
@given(data=st.data())
def test_fuzzed_amass(valid, work, data):
    if data.draw(st.booleans()):
        mutated = data.draw(corrupted(valid["s1_poses.npz"]))
    else:
        mutated = _npz_bytes(data.draw(broken_arrays(_amass())))
    path = _write(work, "s1_poses.npz", mutated)
    reads_or_refuses(loaders.load_amass_motion, path, _valid_motion_clip)


@FUZZ
@given(data=st.data())
def test_fuzzed_humanml3d_index(valid, work, data):
    if data.draw(st.booleans()):
        mutated = data.draw(corrupted(valid["index.csv"]))
    else:
        lines = INDEX.splitlines()
        mutated = ("\n".join(data.draw(st.permutations(lines))) + "\n").encode()
    path = _write(work, "index.csv", mutated)
    reads_or_refuses(loaders.read_humanml3d_index, path, _valid_index)


# ------------------------------------------------------------------------------------------ fuzz: models


def write_edge_checkpoint(path, **kwargs):
    """A small EDGE checkpoint, its Normalizer pickled under EDGE's class paths (fake modules while saving)."""
    scaler = type("MinMaxScaler", (), {"__module__": "dataset.scaler", "__init__": _scaler_init})
    normalizer = type("Normalizer", (), {"__module__": "dataset.preprocess", "__init__": _normalizer_init})
    modules = {name: types.ModuleType(name) for name in ("dataset", "dataset.preprocess", "dataset.scaler")}
    modules["dataset.scaler"].MinMaxScaler = scaler
    modules["dataset.preprocess"].Normalizer = normalizer
    with pytest.MonkeyPatch.context() as patch:
        for name, module in modules.items():
            patch.setitem(sys.modules, name, module)
        _write_edge_checkpoint(path, types.SimpleNamespace(Normalizer=normalizer, forget=lambda: None), **kwargs)
    return path


@pytest.fixture(scope="module")
def edge_checkpoint(tmp_path_factory):
    """The bytes of a small valid EDGE checkpoint."""
    return Files(checkpoint=write_edge_checkpoint(tmp_path_factory.mktemp("edge") / "checkpoint.pt").read_bytes())


def _load_edge(path):
    return load_edge_checkpoint(path, num_heads=4)


def _valid_edge(loaded):
    model, normalizer = loaded
    assert all(bool(torch.isfinite(p).all()) for p in model.parameters()) and normalizer.num_channels == 13


@SLOW_FUZZ
@given(data=st.data())
def test_fuzzed_edge_checkpoint(edge_checkpoint, work, data):
    path = _write(work, "checkpoint.pt", data.draw(corrupted(edge_checkpoint["checkpoint"])))
    reads_or_refuses(_load_edge, path, _valid_edge)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    return make_tiny_model_dir(tmp_path_factory.mktemp("model"))


MODEL_FILES = ("config.json", "diffusion_pytorch_model.safetensors", "normalizer.safetensors", "classes.json",
               "training.json")  # fmt: skip


@SLOW_FUZZ
@given(data=st.data())
def test_fuzzed_model_folder(model_dir, tmp_path_factory, data):
    folder = tmp_path_factory.mktemp("fuzzed_model")
    for name in MODEL_FILES:
        (folder / name).write_bytes((model_dir / name).read_bytes())
    name = data.draw(st.sampled_from(MODEL_FILES))
    path = _write(folder, name, data.draw(corrupted((model_dir / name).read_bytes())))
    loaded = reads_or_refuses(load_pretrained, folder, lambda m: None)
    if loaded is None:
        return
    assert all(bool(torch.isfinite(p).all()) for p in loaded.model.parameters()), path


# ------------------------------------------------------------------------------------------ explicit cases


def _zip_not_npz(path):
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("readme.txt", "not arrays")


def _npy_named_npz(path):
    with open(path, "wb") as handle:
        np.save(handle, np.zeros(3))


def _huge_npy_header(path, key="rotations", shape=(10**12, 22, 3, 3), others=None):
    """An npz whose `key` header declares 10^12 frames over a few bytes of data, beside small valid arrays."""
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f4", "fortran_order": False, "shape": shape})
    others = {"root": np.zeros((2, 3)), "fps": np.asarray(30)} if others is None else others
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr(f"{key}.npy", header.getvalue() + b"\x00" * 64)
        for name, value in others.items():
            archive.writestr(f"{name}.npy", _npy(value))


def _npy(array):
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def _clip_arrays(**changes):
    motion = _motion()
    arrays = {"rotations": motion.rotations.numpy(), "root": motion.root.numpy(), "fps": np.asarray(30)}
    arrays.update(changes)
    return {k: v for k, v in arrays.items() if v is not None}


def _with_nan(array, value=math.nan):
    array = np.array(array.numpy() if isinstance(array, torch.Tensor) else array, dtype=np.float64)
    array.reshape(-1)[5] = value
    return array


NPZ_CASES = {
    "empty": (lambda p: p.write_bytes(b""), ["the file is empty"]),
    "truncated": (lambda p: p.write_bytes(_npz_bytes(_clip_arrays())[:300]), ["not an .npz archive", "truncated"]),
    "text": (lambda p: p.write_text("my notes\n"), ["not an .npz archive", "it holds text"]),
    "zip, not npz": (_zip_not_npz, ["zip archive without .npy arrays", "'readme.txt'"]),
    "npy named npz": (_npy_named_npz, ["a single .npy array, not an .npz archive"]),
    "NaN": (lambda p: np.savez(p, **_clip_arrays(root=_with_nan(_motion().root))),
            ["`root` holds NaN or infinite values", "frame 1"]),
    "inf": (lambda p: np.savez(p, **_clip_arrays(rotations=_with_nan(_motion().rotations, math.inf))),
            ["`rotations` holds NaN or infinite values"]),
    "missing key": (lambda p: np.savez(p, **_clip_arrays(fps=None)),
                    ["missing key 'fps'", "this file holds 'root', 'rotations'"]),
    "wrong shape": (lambda p: np.savez(p, **_clip_arrays(root=np.zeros((FRAMES, 2)))),
                    [f"`root` must be ({FRAMES}, 3), got ({FRAMES}, 2)"]),
    "wrong joints": (lambda p: np.savez(p, **_clip_arrays(rotations=np.zeros((FRAMES, 5, 3, 3)))),
                     [f"`rotations` must be (T, 22 or 24, 3, 3), got ({FRAMES}, 5, 3, 3)"]),
    "zero frames": (lambda p: np.savez(p, **_clip_arrays(rotations=np.zeros((0, 22, 3, 3)), root=np.zeros((0, 3)))),
                    ["`rotations` has 0 frames"]),
    "not rotations": (lambda p: np.savez(p, **_clip_arrays(rotations=2 * _motion().rotations.numpy())),
                      ["`rotations` are not rotation matrices", "frame 0"]),
    "fps 0": (lambda p: np.savez(p, **_clip_arrays(fps=np.asarray(0))), ["`fps` must be a positive finite frame rate"]),
    "fps text": (lambda p: np.savez(p, **_clip_arrays(fps=np.asarray("thirty"))), ["`fps` must be one positive"]),
    "absurd duration": (lambda p: np.savez(p, **_clip_arrays(fps=np.asarray(1e-9))), ["more than 3600 s"]),
    "object array": (lambda p: np.savez(p, **_clip_arrays(root=np.array([None, 1], dtype=object))),
                     ["array 'root' holds Python objects"]),
    "absurd header count": (_huge_npy_header, ["array 'rotations' declares shape (1000000000000, 22, 3, 3)",
                                               "truncated or corrupt"]),
}


@pytest.mark.parametrize("case", list(NPZ_CASES))
def test_npz_clip_cases(tmp_path, case):
    write, messages = NPZ_CASES[case]
    path = tmp_path / "clip.npz"
    write(path)
    with pytest.raises(MotionFileError) as caught:
        read_clip(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: ")
    for expected in messages:
        assert expected in message


class _HugeArray:
    """Pickles as numpy's array constructor asked for a 10^12-element array."""

    def __reduce__(self):
        return np.array(0).__reduce__()[0], (np.ndarray, (10**12,), b"f")


def _pickled(data, protocol=4):
    return pickle.dumps(data, protocol=protocol)


def _flagged_dtype_pickle():
    """An AIST++ pickle whose float64 dtype state sets numpy's "holds object references" flag."""
    data = _pickled(_aist())
    state_end = b"J\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00t"  # the dtype state's elsize, alignment, flags 0
    assert state_end in data
    return data.replace(state_end, state_end[:-2] + b"\x01t")


def test_a_pickled_dtype_state_gives_its_byte_order_only(tmp_path):
    """Corrupt dtype flags ("holds object references") are not taken: the arrays are plain float64."""
    path = tmp_path / AIST_NAME
    path.write_bytes(_flagged_dtype_pickle())
    data = loaders.safe_load_pickle(path)
    assert data["smpl_poses"].dtype == np.float64 and data["smpl_poses"].dtype.flags == 0
    np.testing.assert_array_equal(data["smpl_poses"], _aist()["smpl_poses"])
    big_endian = {**_aist(), "smpl_poses": _aist()["smpl_poses"].astype(">f8")}  # the byte order is still read
    path.write_bytes(_pickled(big_endian))
    poses = loaders.safe_load_pickle(path)["smpl_poses"]
    assert poses.dtype == pickle.loads(_pickled(big_endian))["smpl_poses"].dtype
    np.testing.assert_array_equal(poses, _aist()["smpl_poses"])


def _huge_memo_index_pickle():
    """An empty dict stored at memo index 2^31 - 1 (the C unpickler sizes its memo array by the index)."""
    return b"\x80\x02}r\xff\xff\xff\x7f."


PKL_CASES = {
    "empty": (b"", ["the file is empty"]),
    "truncated": (_pickled(_aist())[:200], ["cannot be read as a pickle", "truncated"]),
    "text": (b"smpl_poses: many\n", ["cannot be read as a pickle"]),
    "NaN": (_pickled({**_aist(), "smpl_poses": _with_nan(_aist()["smpl_poses"])}),
            ["`smpl_poses` holds NaN or infinite values"]),
    "inf trans": (_pickled({**_aist(), "smpl_trans": _with_nan(_aist()["smpl_trans"], -math.inf)}),
                  ["`smpl_trans` holds NaN or infinite values"]),
    "missing key": (_pickled({k: v for k, v in _aist().items() if k != "smpl_trans"}),
                    ["missing key 'smpl_trans'", "this file holds 'smpl_loss', 'smpl_poses', 'smpl_scaling'"]),
    "wrong shape": (_pickled({**_aist(), "smpl_poses": np.zeros((4, 70))}),
                    ["`smpl_poses` must be (T, 72), got (4, 70)"]),
    "zero frames": (_pickled({**_aist(), "smpl_poses": np.zeros((0, 72)), "smpl_trans": np.zeros((0, 3))}),
                    ["`smpl_poses` has 0 frames"]),
    "not an array": (_pickled({**_aist(), "smpl_poses": [[0.0] * 72] * 4}), ["`smpl_poses` must be a numeric array"]),
    "scaling 0": (_pickled({**_aist(), "smpl_scaling": np.array([0.0])}), ["`smpl_scaling` must be a positive finite"]),
    "absurd array": (_pickled({**_aist(), "smpl_poses": _HugeArray()}), ["a pickled array claims 4000000000000 bytes"]),
    "object array": (_pickled({**_aist(), "smpl_poses": np.array([None], dtype=object)}),
                     ["refusing to load an object array"]),
    "absurd memo index": (_huge_memo_index_pickle(), ["missing key 'smpl_poses'", "this file holds none"]),
}


@pytest.mark.parametrize("case", list(PKL_CASES))
def test_aist_pkl_cases(tmp_path, case):
    data, messages = PKL_CASES[case]
    path = tmp_path / AIST_NAME
    path.write_bytes(data)
    tracemalloc.start()
    try:
        for read in (loaders.load_aist_motion, read_clip):
            with pytest.raises(MotionFileError) as caught:
                read(path)
            assert str(caught.value).startswith(f"{path}: ")
            for expected in messages:
                assert expected in str(caught.value)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 64 * 2**20  # no count the file declares is allocated


def test_amass_folder_reads_motion_files_only_and_counts_the_others(tmp_path, caplog):
    (tmp_path / "CMU" / "01").mkdir(parents=True)
    np.savez(tmp_path / "CMU" / "01" / "01_01_poses.npz", **_amass())
    np.savez(tmp_path / "CMU" / "01" / "shape.npz", betas=np.zeros(16), gender=np.array("male"))
    (tmp_path / "X").mkdir()
    np.savez(tmp_path / "X" / "take_stageii.npz", **_amass(width=165, seed=1))
    np.savez(tmp_path / "X" / "female_stagei.npz", betas=np.zeros(16))
    found = loaders.find_amass_motions(tmp_path)
    assert [p.name for p in found.motions] == ["01_01_poses.npz", "take_stageii.npz"]
    assert [p.name for p in found.skipped] == ["shape.npz", "female_stagei.npz"]
    with caplog.at_level(logging.WARNING, logger="dpa_edge.data.loaders"):
        clips = loaders.load_amass(tmp_path)
    assert [c.name for c in clips] == ["CMU/01/01_01_poses", "X/take_stageii"]
    assert "read 2 AMASS motion files" in caplog.text and "skipped 2 other npz files" in caplog.text
    # read directly, a body-shape file names the missing key and what it holds
    with pytest.raises(MotionFileError, match=r"shape\.npz: missing key 'poses'.*this file holds 'betas', 'gender'"):
        loaders.load_amass_motion(tmp_path / "CMU" / "01" / "shape.npz")


AMASS_CASES = {
    "empty": (b"", ["the file is empty"]),
    "truncated": (_npz_bytes(_amass())[:500], ["not an .npz archive"]),
    "text": (b"poses,trans\n", ["not an .npz archive", "it holds text"]),
    "NaN poses": (_npz_bytes({**_amass(), "poses": _with_nan(_amass()["poses"])}), ["`poses` holds NaN or infinite"]),
    "inf trans": (_npz_bytes({**_amass(), "trans": _with_nan(_amass()["trans"], math.inf)}), ["`trans` holds NaN"]),
    "huge poses": (_npz_bytes({**_amass(), "poses": _with_nan(_amass()["poses"], 1e300)}),
                   ["too large to be rotations and positions"]),
    "trans frames": (_npz_bytes({**_amass(), "trans": np.zeros((3, 3))}), ["`trans` must be (32, 3), got (3, 3)"]),
    "zero frames": (_npz_bytes({**_amass(), "poses": np.zeros((0, 156)), "trans": np.zeros((0, 3))}),
                    ["`poses` has 0 frames"]),
    "rate text": (_npz_bytes({**_amass(), "mocap_framerate": np.array("fast")}), ["`mocap_framerate` must be one"]),
    "rate absurd": (_npz_bytes({**_amass(), "mocap_framerate": np.array(1e-6)}), ["more than 3600 s"]),
    "zip, not npz": (None, ["zip archive without .npy arrays"]),
    "absurd header count": (None, ["array 'poses' declares shape (1000000000000, 156)", "truncated or corrupt"]),
}


@pytest.mark.parametrize("case", list(AMASS_CASES))
def test_amass_cases(tmp_path, case):
    data, messages = AMASS_CASES[case]
    path = tmp_path / "s_poses.npz"
    if case == "absurd header count":
        _huge_npy_header(path, "poses", (10**12, 156), {"trans": np.zeros((2, 3)), "mocap_framerate": np.asarray(60)})
    elif data is None:
        NPZ_CASES[case][0](path)
    else:
        path.write_bytes(data)
    with pytest.raises(MotionFileError) as caught:
        loaders.load_amass_motion(path)
    assert str(caught.value).startswith(f"{path}: ")
    for expected in messages:
        assert expected in str(caught.value)


def _small_bvh():
    return bvh_text(_motion(frames=3))


def _nested_bvh(depth):
    opening = "".join(f"JOINT j{i}\n{{\nOFFSET 0 1 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n" for i in range(depth))
    return ("HIERARCHY\nROOT hips\n{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n" + opening
            + "}\n" * (depth + 1) + "MOTION\nFrames: 1\nFrame Time: 0.0333333\n" + "0 " * 3 * (depth + 1) + "\n")


BVH_CASES = {
    "empty": ("", ["the file is empty"]),
    "truncated": (_small_bvh()[:400], ["not a BVH file"]),
    "hierarchy ends early": (_small_bvh().split("MOTION")[0][:-40] + "\nMOTION\n",
                             ["the HIERARCHY section ends early"]),
    "binary": ("\x00\x01\x02 PK\x03\x04", ["not a BVH file"]),
    "no frames": (_small_bvh().split("Frames:")[0] + "Frames: 0\nFrame Time: 0.0333333\n",
                  ["the MOTION section has no frames"]),
    "frames not a number": (_small_bvh().replace("Frames: 3", "Frames: many"),
                            ["'Frames:' must be followed by a whole number, got 'many'"]),
    "NaN value": (_small_bvh().rsplit("\n", 2)[0] + "\n" + " ".join(["nan"] * 69) + "\n",
                  ["frame 2 holds NaN or infinite values"]),
    "not a number": (_small_bvh().rsplit("\n", 2)[0] + "\n" + " ".join(["x"] * 69) + "\n",
                     ["frame 2 holds 'x', not a number"]),
    "NaN offset": (_small_bvh().replace("OFFSET 0.000000 0.000000 0.000000", "OFFSET nan 0 0", 1),
                   ["expected 3 finite numbers"]),
    "nested too deep": (_nested_bvh(300), ["joints nested deeper than 256 levels"]),
    "absurd frame time": (_small_bvh().replace("Frame Time: 0.03333333", "Frame Time: 1e300"), ["more than 3600 s"]),
    "short frame line": (_small_bvh().rstrip("\n").rsplit(" ", 1)[0] + "\n",
                         ["frame 2 has 68 values, the hierarchy declares 69 channels"]),
}


@pytest.mark.parametrize("case", list(BVH_CASES))
def test_bvh_cases(tmp_path, case):
    text, messages = BVH_CASES[case]
    path = tmp_path / "clip.bvh"
    path.write_text(text)
    for read in (read_bvh, read_clip):
        with pytest.raises(MotionFileError) as caught:
            read(path)
        assert str(caught.value).startswith(f"{path}: ")
        for expected in messages:
            assert expected in str(caught.value)


def test_bvh_with_an_absurd_frame_count_is_refused_without_allocating_it(tmp_path):
    path = tmp_path / "clip.bvh"
    path.write_text(_small_bvh().replace("Frames: 3", "Frames: 999999999"))
    tracemalloc.start()
    started = time.perf_counter()
    try:
        with pytest.raises(MotionFileError, match="'Frames: 999999999' declared but only 3 frame lines found"):
            read_bvh(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 16 * 2**20 and time.perf_counter() - started < 5


INDEX_CASES = {
    "empty": (b"", ["the file is empty"]),
    "truncated": (INDEX[:20].encode(), ["missing column 'start_frame'", "this file has ['source_path', 'start_fr']"]),
    "binary": (b"\x89PNG\r\n\x1a\n\x00\x00", ["missing column 'source_path'"]),
    "frame not a number": (INDEX.replace(",0,20,", ",zero,20,").encode(),
                           ["line 2: start_frame and end_frame must be whole numbers, got 'zero' and '20'"]),
    "short row": (INDEX.replace(",0,20,000001.npy", ",0").encode(), ["line 2 does not have the header's 4 columns"]),
    "long row": ((INDEX + "a,1,2,b.npy,extra\n").encode(), ["line 5 does not have the header's 4 columns"]),
}


@pytest.mark.parametrize("case", list(INDEX_CASES))
def test_humanml3d_index_cases(tmp_path, case):
    data, messages = INDEX_CASES[case]
    path = tmp_path / "index.csv"
    path.write_bytes(data)
    with pytest.raises(MotionFileError) as caught:
        loaders.read_humanml3d_index(path)
    assert str(caught.value).startswith(f"{path}: ")
    for expected in messages:
        assert expected in str(caught.value)


def test_valid_files_read_back(valid, work):
    """The fuzzers' starting points are valid (so what they refuse is the mutation)."""
    for name in ("clip.npz", "clip.pkl", "clip.bvh", AIST_NAME):
        _valid_clip(read_clip(_write(work, name, valid[name])))
    _valid_motion_clip(loaders.load_aist_motion(work / AIST_NAME))
    _valid_motion_clip(loaders.load_amass_motion(_write(work, "s1_poses.npz", valid["s1_poses.npz"])))
    rows = loaders.read_humanml3d_index(_write(work, "index.csv", valid["index.csv"]))
    assert [r["new_name"] for r in rows] == ["000001.npy", "000003.npy"]


@pytest.mark.parametrize("case", ["empty", "truncated", "text"])
def test_edge_checkpoint_cases(edge_checkpoint, tmp_path, case):
    path = tmp_path / "checkpoint.pt"
    data = edge_checkpoint["checkpoint"]
    path.write_bytes({"empty": b"", "truncated": data[: len(data) // 2],
                      "text": b"weights\n"}[case])  # fmt: skip
    with pytest.raises(MotionFileError) as caught:
        _load_edge(path)
    assert str(caught.value).startswith(f"{path}: ")


def test_edge_checkpoint_with_nan_weights_is_refused(tmp_path):
    torch.manual_seed(0)
    ema = DanceDecoder(**TINY, cond_feature_dim=35)
    with torch.no_grad():
        ema.input_projection.weight[0, 0] = math.nan
    path = write_edge_checkpoint(tmp_path / "checkpoint.pt", ema=ema)
    with pytest.raises(MotionFileError, match=r"checkpoint\.pt: the weights hold NaN or infinite values \(in "
                                              r"`input_projection\.weight`\)"):  # fmt: skip
        _load_edge(path)


def _copy_model(model_dir, folder):
    folder.mkdir()
    for name in MODEL_FILES:
        (folder / name).write_bytes((model_dir / name).read_bytes())
    return folder


def test_model_folder_cases(model_dir, tmp_path):
    weights = "diffusion_pytorch_model.safetensors"
    folder = _copy_model(model_dir, tmp_path / "nan")
    tensors = load_file(str(folder / weights))
    next(iter(tensors.values())).reshape(-1)[0] = math.nan
    save_file(tensors, str(folder / weights), metadata={"format": "pt"})
    with pytest.raises(MotionFileError, match=rf"nan/{weights}: the model directory is corrupt or incomplete: the "
                                              "weights hold NaN or infinite values"):  # fmt: skip
        load_pretrained(folder)
    folder = _copy_model(model_dir, tmp_path / "renamed")
    tensors = load_file(str(folder / weights))
    tensors["blass_embedding.weight"] = tensors.pop("class_embedding.weight")  # one flipped byte in the header
    save_file(tensors, str(folder / weights), metadata={"format": "pt"})
    with pytest.raises(MotionFileError, match=rf"renamed/{weights}: .*the weights do not match the config's model: "
                                              r"missing \['class_embedding\.weight'\], unexpected "
                                              r"\['blass_embedding\.weight'\]"):  # fmt: skip
        load_pretrained(folder)
    folder = _copy_model(model_dir, tmp_path / "truncated")
    (folder / "normalizer.safetensors").write_bytes((model_dir / "normalizer.safetensors").read_bytes()[:100])
    with pytest.raises(MotionFileError, match=r"truncated/normalizer\.safetensors: the model directory is corrupt"):
        load_pretrained(folder)
    folder = _copy_model(model_dir, tmp_path / "classes")
    (folder / "classes.json").write_text(json.dumps({"everyday": 0}))
    with pytest.raises(MotionFileError, match=r"classes/classes\.json: .*must hold a JSON list of class names"):
        load_pretrained(folder)
    folder = _copy_model(model_dir, tmp_path / "empty")
    (folder / "config.json").write_bytes(b"")
    with pytest.raises(MotionFileError, match=r"empty/config\.json: .*the file is empty"):
        load_pretrained(folder)


# ------------------------------------------------------------------------------------------ the CLI


def _transition(model_dir, clip, out):
    return ["transition", "--quiet", "--source", "everyday", "--target", "dance", "--segments", "2", "--steps", "1",
            "--model", str(model_dir), "--continue-from", str(clip), "--out", str(out)]


CLI_CLIPS = {
    "notes.npz": lambda p: p.write_text("these are my notes, not a motion\n"),
    "archive.npz": _zip_not_npz,
    "cut.npz": lambda p: p.write_bytes(_npz_bytes(_clip_arrays())[:-100]),
    "nan.npz": lambda p: np.savez(p, **_clip_arrays(root=_with_nan(_motion().root))),
    "cut.bvh": lambda p: p.write_text(_small_bvh()[:300]),
    "gBR_cut.pkl": lambda p: p.write_bytes(_pickled(_aist())[:100]),
}


@pytest.mark.parametrize("name", list(CLI_CLIPS))
def test_cli_refuses_a_malformed_clip_in_one_line_with_exit_code_2(capsys, model_dir, tmp_path, name):
    clip = tmp_path / name
    CLI_CLIPS[name](clip)
    out_dir = tmp_path / "OUT"
    out_dir.mkdir()
    code = cli.main(_transition(model_dir, clip, out_dir / "t.npz"))
    out, err = capsys.readouterr()
    assert code == 2
    assert err.startswith("dpa-motion: error: ") and err.endswith("\n") and err.count("\n") == 1, err
    assert str(clip) in err and "Traceback" not in err and "allow_pickle" not in err
    assert list(out_dir.iterdir()) == []


def test_cli_names_notes_npz_and_what_it_is(capsys, model_dir, tmp_path):
    clip = tmp_path / "notes.npz"
    clip.write_text("remember: continue from the dance clip\n")
    code = cli.main(_transition(model_dir, clip, tmp_path / "t.npz"))
    err = capsys.readouterr().err
    assert code == 2 and f"dpa-motion: error: {clip}: not an .npz archive" in err and "it holds text" in err
    assert not (tmp_path / "t.npz").exists()

