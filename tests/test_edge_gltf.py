"""Binary glTF (``.glb``) export: container layout, scene structure, FK of the node animation, validators.

Three checks of the same file, from independent readers:

- our own: the GLB is parsed here with `struct` / `json`, and world joint positions are recomputed by forward
  kinematics from the nodes' rest TRS and the animation's keys, to match the motion's joints (Y-up) within 1e-4 m;
- the Khronos glTF-Validator (npm ``gltf-validator``, run under node): 0 errors. The package is looked for in
  ``$DPA_GLTF_VALIDATOR_DIR`` or ``~/.cache/dpa-guidance/gltf-validator`` (``$XDG_CACHE_HOME`` honoured), each a
  ``npm install --prefix DIR gltf-validator`` folder; if it is in neither and npm is present, it is installed into
  the cache folder; without node, or with no registry, the test skips and says why;
- Blender (``blender -b``, skipped when it is not on PATH): its glTF importer's world bone heads match the
  motion's Z-up joints within 1 cm (Blender's world is Z-up like the motion).
"""

import functools
import json
import os
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from test_edge_export import make_tiny_model_dir

from dpa_edge import cli
from dpa_edge.io.export import SUPPORTED_EXTENSIONS, check_extension, write_glb, write_motion, z_up_to_y_up_matrix
from dpa_edge.model.assembly import AssembledMotion
from dpa_edge.model.rotations import axis_angle_to_matrix, matrix_to_rotation_6d
from dpa_edge.model.skeleton import SMPL_22, SMPL_24, forward_kinematics

FK_TOLERANCE = 1e-4  # metres
BLENDER_TOLERANCE = 0.01  # metres


def synthetic_motion(num_joints: int, frames: int = 40, fps: int = 30, seed: int = 0) -> AssembledMotion:
    """A smooth random motion (Z-up, as the sampler's): large joint turns, the root walking and turning."""
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(frames, dtype=torch.float64)[:, None, None] / fps
    amplitude = 2.5 * torch.rand(1, num_joints, 3, generator=g, dtype=torch.float64)
    phase = 6.3 * torch.rand(1, num_joints, 3, generator=g, dtype=torch.float64)
    axis_angle = amplitude * torch.sin(2.0 * t + phase)  # up to 2.5 rad about each axis: quaternion signs flip
    axis_angle[:, 0] += torch.tensor([torch.pi / 2, 0.0, 0.0], dtype=torch.float64)  # EDGE's Y-up -> Z-up root
    rotations = axis_angle_to_matrix(axis_angle)
    time = t[:, 0, 0]
    root = torch.stack((0.8 * time, 0.3 * torch.sin(3 * time), 0.9 + 0.05 * torch.cos(5 * time)), dim=-1)
    joints = forward_kinematics(rotations, root)
    features = torch.cat((torch.zeros(frames, 4, dtype=torch.float64), root,
                          matrix_to_rotation_6d(rotations).flatten(-2)), dim=-1)  # fmt: skip
    return AssembledMotion(features.float(), rotations.float(), root.float(), joints.float(), fps)


# ------------------------------------------------------------------------------------------ a GLB reader


def read_glb(path: Path) -> tuple[dict, bytes, bytes]:
    """(JSON, BIN chunk, raw JSON chunk) of a GLB, checking the header and the chunk layout on the way."""
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<III", data, 0)
    assert magic == 0x46546C67 and data[:4] == b"glTF" and version == 2 and length == len(data)
    json_length, json_type = struct.unpack_from("<II", data, 12)
    assert json_type == 0x4E4F534A and json_length % 4 == 0
    text = data[20 : 20 + json_length]
    offset = 20 + json_length
    bin_length, bin_type = struct.unpack_from("<II", data, offset)
    assert bin_type == 0x004E4942 and bin_length % 4 == 0
    binary = data[offset + 8 : offset + 8 + bin_length]
    assert offset + 8 + bin_length == length
    return json.loads(text.decode("utf-8")), binary, text


_DTYPES = {5126: np.float32, 5121: np.uint8, 5123: np.uint16, 5125: np.uint32}
_WIDTHS = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def accessor(document: dict, binary: bytes, index: int) -> np.ndarray:
    """The accessor's data, (count, components) or (count,) for scalars (tightly packed views only)."""
    acc = document["accessors"][index]
    view = document["bufferViews"][acc["bufferView"]]
    assert "byteStride" not in view
    dtype, width = np.dtype(_DTYPES[acc["componentType"]]).newbyteorder("<"), _WIDTHS[acc["type"]]
    start = view["byteOffset"] + acc.get("byteOffset", 0)
    values = np.frombuffer(binary, dtype=dtype, count=acc["count"] * width, offset=start)
    assert values.nbytes <= view["byteLength"]
    return values if width == 1 else values.reshape(acc["count"], width)


def quaternion_matrices(xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) stored x, y, z, w (glTF's order)."""
    x, y, z, w = np.moveaxis(xyzw.astype(np.float64), -1, 0)
    return np.stack((1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
                     2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
                     2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)), axis=-1).reshape(
        *xyzw.shape[:-1], 3, 3)  # fmt: skip


def animated_world_matrices(document: dict, binary: bytes) -> tuple[list[str], np.ndarray]:
    """Joint names and world matrices (T, J, 4, 4) at every key, by FK over the node tree's animated TRS."""
    nodes = document["nodes"]
    (animation,) = document["animations"]
    times = {accessor(document, binary, s["input"]).tobytes() for s in animation["samplers"]}
    assert len(times) == 1  # every channel is keyed at the same times
    frames = accessor(document, binary, animation["samplers"][0]["input"]).shape[0]
    rotation = {i: quaternion_matrices(np.asarray(n.get("rotation", [0, 0, 0, 1])))[None].repeat(frames, 0)
                for i, n in enumerate(nodes)}  # fmt: skip
    translation = {i: np.asarray(n.get("translation", [0, 0, 0]), float)[None].repeat(frames, 0)
                   for i, n in enumerate(nodes)}  # fmt: skip
    for channel in animation["channels"]:
        sampler = animation["samplers"][channel["sampler"]]
        assert sampler["interpolation"] == "LINEAR"
        values = accessor(document, binary, sampler["output"]).astype(np.float64)
        node, path = channel["target"]["node"], channel["target"]["path"]
        if path == "rotation":
            np.testing.assert_allclose(np.linalg.norm(values, axis=-1), 1.0, atol=1e-6)
            rotation[node] = quaternion_matrices(values)
        else:
            assert path == "translation"
            translation[node] = values
    parent = {child: i for i, n in enumerate(nodes) for child in n.get("children", [])}
    joints = document["skins"][0]["joints"]
    world: dict[int, np.ndarray] = {}

    def world_of(node: int) -> np.ndarray:
        if node not in world:
            local = np.tile(np.eye(4), (frames, 1, 1))
            local[:, :3, :3], local[:, :3, 3] = rotation[node], translation[node]
            world[node] = local if node not in parent else world_of(parent[node]) @ local
        return world[node]

    return [nodes[j]["name"] for j in joints], np.stack([world_of(j) for j in joints], axis=1)


def y_up(points: torch.Tensor) -> np.ndarray:
    """Z-up points (..., 3) in glTF's Y-up frame."""
    return (points.double() @ z_up_to_y_up_matrix().T).numpy()


# ------------------------------------------------------------------------------------------ fixtures


@pytest.fixture(scope="module", params=[22, 24], ids=["smpl22", "smpl24"])
def written(request, tmp_path_factory):
    motion = synthetic_motion(request.param)
    path = write_glb(tmp_path_factory.mktemp("glb") / "motion.glb", motion)
    return motion, path


@pytest.fixture(scope="module")
def cli_files(tmp_path_factory):
    """The same transition written by ``dpa-motion transition`` as .npz and as .glb (tiny model, same seed)."""
    root = tmp_path_factory.mktemp("cli")
    model = make_tiny_model_dir(root / "tiny")
    files = {}
    for extension in (".npz", ".glb"):
        files[extension] = root / f"t{extension}"
        argv = ["transition", "--source", "everyday", "--target", "dance", "--segments", "3", "--steps", "3",
                "--model", str(model), "--quiet", "--out", str(files[extension])]  # fmt: skip
        assert cli.main(argv) == 0
    return files


# ------------------------------------------------------------------------------------------ our reader


def test_container_chunks_are_aligned_and_padded(written):
    _, path = written
    document, binary, text = read_glb(path)
    assert text == text.rstrip(b" ") + b" " * (len(text) - len(text.rstrip(b" ")))  # padded with spaces only
    assert document["asset"]["version"] == "2.0"
    (buffer,) = document["buffers"]
    assert "uri" not in buffer and buffer["byteLength"] == len(binary)
    end = 0
    for view in document["bufferViews"]:
        assert view["buffer"] == 0 and view["byteOffset"] % 4 == 0
        assert binary[end : view["byteOffset"]].strip(b"\0") == b""  # gaps between views are zeros
        end = view["byteOffset"] + view["byteLength"]
    assert end <= len(binary) and binary[end:].strip(b"\0") == b""  # the BIN chunk's tail padding is zeros


def test_nodes_skin_and_mesh_follow_the_skeleton(written):
    motion, path = written
    document, binary, _ = read_glb(path)
    skeleton = SMPL_24 if motion.rotations.shape[1] == 24 else SMPL_22
    nodes, (skin,), (mesh,) = document["nodes"], document["skins"], document["meshes"]
    joints = skin["joints"]
    assert [nodes[j]["name"] for j in joints] == list(skeleton.names)
    parent = {child: i for i, n in enumerate(nodes) for child in n.get("children", [])}
    assert [parent.get(j, -1) for j in joints] == [joints.index(p) if p >= 0 else -1 for p in skeleton.parents]
    np.testing.assert_allclose([nodes[j].get("translation", [0, 0, 0]) for j in joints[1:]], skeleton.offsets[1:])
    assert all("rotation" not in nodes[j] and "scale" not in nodes[j] for j in joints)  # the bind pose is the rest
    (scene,) = document["scenes"]
    figure = next(n for n in nodes if "mesh" in n)
    assert figure["skin"] == 0 and set(scene["nodes"]) == {joints[0], nodes.index(figure)} and skin["skeleton"] == 0
    # Inverse bind matrices: the inverse of each joint's rest world matrix (a translation by the summed offsets).
    ibm = accessor(document, binary, skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
    rest = np.zeros((len(joints), 3))
    for j in range(1, len(joints)):
        rest[j] = rest[skeleton.parents[j]] + skeleton.offsets[j]
    expected = np.tile(np.eye(4), (len(joints), 1, 1))
    expected[:, :3, 3] = -rest
    np.testing.assert_allclose(ibm, expected, atol=1e-6)
    (primitive,) = mesh["primitives"]
    attributes = primitive["attributes"]
    assert set(attributes) == {"POSITION", "NORMAL", "JOINTS_0", "WEIGHTS_0"} and primitive.get("mode", 4) == 4
    position_accessor = document["accessors"][attributes["POSITION"]]
    positions = accessor(document, binary, attributes["POSITION"])
    assert position_accessor["min"] == positions.min(0).tolist()
    assert position_accessor["max"] == positions.max(0).tolist()
    weights, influences = (accessor(document, binary, attributes[k]) for k in ("WEIGHTS_0", "JOINTS_0"))
    np.testing.assert_allclose(weights.sum(-1), 1.0)
    assert influences.max() < len(joints) and set(influences[:, 0]) == set(range(len(joints)))
    indices = accessor(document, binary, primitive["indices"])
    assert len(indices) % 3 == 0 and indices.max() < len(positions)


def test_animation_keys_every_joint_at_frame_times(written):
    motion, path = written
    document, binary, _ = read_glb(path)
    (animation,) = document["animations"]
    joints = document["skins"][0]["joints"]
    targets = sorted((c["target"]["node"], c["target"]["path"]) for c in animation["channels"])
    assert targets == sorted([(j, "rotation") for j in joints] + [(joints[0], "translation")])
    time_accessor = document["accessors"][animation["samplers"][0]["input"]]
    times = accessor(document, binary, animation["samplers"][0]["input"])
    np.testing.assert_allclose(times, np.arange(motion.num_frames) / motion.fps, rtol=1e-6)
    assert time_accessor["min"] == [float(times[0])] and time_accessor["max"] == [float(times[-1])]
    for sampler in animation["samplers"]:
        values = accessor(document, binary, sampler["output"])
        assert values.shape[0] == motion.num_frames
        if values.shape[1] == 4:  # consecutive keys in one hemisphere: LINEAR slerps take the short way
            assert (np.sum(values[1:] * values[:-1], axis=-1) >= 0).all()


def test_forward_kinematics_of_the_nodes_gives_the_motion_joints_y_up(written):
    motion, path = written
    document, binary, _ = read_glb(path)
    names, world = animated_world_matrices(document, binary)
    expected = y_up(motion.joints)
    error = np.abs(world[..., :3, 3] - expected).max()
    assert error < FK_TOLERANCE, f"max joint error {error:.2e} m"
    assert np.ptp(world[..., 1, 3]) > 0.5  # the figure is upright in Y: head above the feet


def test_skinned_joint_cubes_follow_their_joints(written):
    """Skinning (world @ inverse bind) moves each joint's cube onto the animated joint."""
    motion, path = written
    document, binary, _ = read_glb(path)
    _, world = animated_world_matrices(document, binary)
    skin, attributes = document["skins"][0], document["meshes"][0]["primitives"][0]["attributes"]
    ibm = accessor(document, binary, skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
    positions = accessor(document, binary, attributes["POSITION"]).astype(np.float64)
    influences = accessor(document, binary, attributes["JOINTS_0"])[:, 0]
    frame = motion.num_frames // 2
    skinning = world[frame] @ ibm  # (J, 4, 4)
    homogeneous = np.concatenate((positions, np.ones((len(positions), 1))), axis=1)
    skinned = np.einsum("vij,vj->vi", skinning[influences], homogeneous)[:, :3]
    expected = y_up(motion.joints[frame])
    for joint in range(len(skin["joints"])):
        cube = skinned[influences == joint][:24]  # each joint's first box is its cube
        np.testing.assert_allclose(cube.mean(0), expected[joint], atol=FK_TOLERANCE)


def test_the_cli_writes_the_same_motion_as_its_npz(cli_files):
    document, binary, _ = read_glb(cli_files[".glb"])
    names, world = animated_world_matrices(document, binary)
    npz = np.load(cli_files[".npz"])
    assert names == list(SMPL_22.names[: npz["joints"].shape[1]])
    assert document["animations"][0]["extras"]["fps"] == float(npz["fps"])
    error = np.abs(world[..., :3, 3] - y_up(torch.from_numpy(npz["joints"]))).max()
    assert error < FK_TOLERANCE, f"max joint error {error:.2e} m"


def test_write_motion_dispatches_glb_and_lists_it_among_the_extensions(tmp_path):
    assert ".glb" in SUPPORTED_EXTENSIONS
    path = write_motion(tmp_path / "m.GLB", synthetic_motion(22, frames=3))
    assert path.read_bytes()[:4] == b"glTF"
    with pytest.raises(ValueError, match=r"\.bvh, .*\.glb"):
        check_extension("motion.gltf")


def test_the_cli_refuses_an_unknown_extension_listing_glb(capsys, tmp_path):
    out = tmp_path / "t.gltf"
    code = cli.main(["transition", "--source", "everyday", "--target", "dance", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "unsupported output file" in err and ", ".join(SUPPORTED_EXTENSIONS) in err
    assert ".glb" in err and not out.exists()


def test_single_frame_and_bad_input(tmp_path):
    document, binary, _ = read_glb(write_glb(tmp_path / "one.glb", synthetic_motion(22, frames=1)))
    assert accessor(document, binary, document["animations"][0]["samplers"][0]["input"]).tolist() == [0.0]
    motion = synthetic_motion(22, frames=2)
    with pytest.raises(ValueError, match="fps"):
        write_glb(tmp_path / "bad.glb", AssembledMotion(motion.features, motion.rotations, motion.root,
                                                        motion.joints, 0))  # fmt: skip
    assert not (tmp_path / "bad.glb").exists()


# ------------------------------------------------------------------------------------------ Khronos validator

VALIDATE_JS = """
const validator = require(process.argv[2]);
const bytes = new Uint8Array(require("fs").readFileSync(process.argv[3]));
validator.validateBytes(bytes).then((report) => console.log(JSON.stringify(report)))
  .catch((error) => { console.error(String(error)); process.exit(1); });
"""


def _validator_package() -> Path:
    """The folder of the npm ``gltf-validator`` package (installing it into the cache if needed), or skip."""
    if shutil.which("node") is None:
        pytest.skip("node is not on PATH: the Khronos glTF-Validator (npm gltf-validator) runs under node")
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "dpa-guidance" / "gltf-validator"
    prefixes = [Path(p) for p in [os.environ.get("DPA_GLTF_VALIDATOR_DIR")] if p] + [cache]
    for prefix in prefixes:
        if (prefix / "node_modules" / "gltf-validator" / "package.json").is_file():
            return prefix / "node_modules" / "gltf-validator"
    if shutil.which("npm") is None:
        pytest.skip(f"npm gltf-validator is not installed (looked in {', '.join(map(str, prefixes))}) and npm is "
                    "not on PATH to install it")  # fmt: skip
    cache.mkdir(parents=True, exist_ok=True)
    try:
        done = subprocess.run(["npm", "install", "--prefix", str(cache), "--no-audit", "--no-fund", "gltf-validator"],
                              capture_output=True, text=True, timeout=180)  # fmt: skip
    except subprocess.TimeoutExpired:
        pytest.skip("`npm install gltf-validator` timed out (is the npm registry reachable?)")
    package = cache / "node_modules" / "gltf-validator"
    if done.returncode != 0 or not (package / "package.json").is_file():
        pytest.skip(f"`npm install gltf-validator` failed (is the npm registry reachable?): {done.stderr[-300:]}")
    return package


def validator_issues(path: Path, workdir: Path) -> dict:
    """The ``issues`` of the Khronos validator's report on `path` (skips when the validator is unavailable)."""
    package = _validator_package()
    script = workdir / "validate.js"
    script.write_text(VALIDATE_JS)
    done = subprocess.run(["node", str(script), str(package), str(path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)["issues"]


def test_khronos_validator_reports_no_errors(written, tmp_path):
    issues = validator_issues(written[1], tmp_path)
    assert issues["numErrors"] == 0, issues["messages"]
    assert issues["numWarnings"] == 0, issues["messages"]


def test_khronos_validator_accepts_the_cli_output(cli_files, tmp_path):
    issues = validator_issues(cli_files[".glb"], tmp_path)
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]


# ------------------------------------------------------------------------------------------ Blender

# Run by Blender's own Python (no numpy needed): import the .glb, step through the frames, write the world
# position of every bone head (glTF joints become bones of one armature) per frame.
BLENDER_SCRIPT = """
import json
import sys

try:  # Debian's Blender 3.4 glTF importer uses numpy's `np.bool`, which numpy 1.24 removed
    import numpy
    if "bool" not in vars(numpy):
        numpy.bool = bool
except ImportError:
    pass

import bpy

glb, out, fps = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
scene.render.fps, scene.render.fps_base = round(float(fps)), 1.0  # the importer keys frame = time * fps
bpy.ops.import_scene.gltf(filepath=glb)
(armature,) = [o for o in scene.objects if o.type == "ARMATURE"]
(action,) = bpy.data.actions
first, last = (int(round(f)) for f in action.frame_range)
names = [bone.name for bone in armature.pose.bones]
frames = []
for frame in range(first, last + 1):
    scene.frame_set(frame)
    frames.append([list(armature.matrix_world @ bone.head) for bone in armature.pose.bones])
meshes = [o.name for o in scene.objects if o.type == "MESH"]
with open(out, "w") as handle:
    json.dump({"version": bpy.app.version_string, "names": names, "frames": frames, "meshes": meshes,
               "first": first}, handle)
"""


BLENDER_PROBE = """
import sys
try:
    import numpy
    import io_scene_gltf2
except Exception as error:
    print(f"glTF importer cannot load: {type(error).__name__}: {error}")
    sys.exit(1)
"""


@functools.lru_cache(maxsize=1)
def blender_gltf_problem() -> str | None:
    """Why Blender cannot import glTF here (not on PATH, its importer or numpy does not load), or None."""
    blender = shutil.which("blender")
    if blender is None:
        return "blender is not on PATH"
    command = [blender, "-b", "--factory-startup", "--python-exit-code", "1", "--python-expr", BLENDER_PROBE]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as error:
        return f"blender does not run: {error}"
    if done.returncode != 0:
        said = [line for line in (done.stdout + done.stderr).splitlines() if "cannot load" in line or "Error" in line]
        reason = said[-1].strip() if said else f"exit code {done.returncode}"
        return (f"blender is present but its glTF importer cannot load ({reason}); Debian's needs python3-numpy "
                "(.ci/run installs it as root)")
    return None


def blender_joint_positions(path: Path, fps: float, workdir: Path) -> tuple[list[str], np.ndarray]:
    """Bone names and world bone heads (T, J, 3) of `path` imported by Blender (skips, saying why, without one)."""
    problem = blender_gltf_problem()
    if problem is not None:
        pytest.skip(problem)
    blender = shutil.which("blender")
    script, out = workdir / "import_glb.py", workdir / "positions.json"
    script.write_text(BLENDER_SCRIPT)
    command = [blender, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(script), "--",
               str(path), str(out), str(fps)]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and out.is_file(), done.stdout[-2000:] + done.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["meshes"] == ["figure"]
    print(f"Blender {result['version']}: ", end="")
    return result["names"], np.asarray(result["frames"])


def check_blender_positions(path: Path, joints: np.ndarray, fps: float, workdir: Path) -> None:
    """Blender's bone heads (Z-up world) against the motion's Z-up `joints` (T, J, 3), within 1 cm."""
    skeleton = SMPL_24 if joints.shape[1] == 24 else SMPL_22
    names, positions = blender_joint_positions(path, fps, workdir)
    assert sorted(names) == sorted(skeleton.names) and positions.shape == joints.shape
    error = np.abs(positions - joints[:, [skeleton.names.index(name) for name in names]]).max()
    print(f"max joint error {error * 100:.5f} cm over {joints.shape[0]} frames x {joints.shape[1]} joints")
    assert error < BLENDER_TOLERANCE, f"max joint error {error * 100:.3f} cm"


def test_blender_imports_the_same_joint_positions(written, tmp_path):
    motion, path = written
    check_blender_positions(path, motion.joints.double().numpy(), motion.fps, tmp_path)


def test_blender_imports_the_cli_glb_as_its_npz(cli_files, tmp_path):
    npz = np.load(cli_files[".npz"])
    check_blender_positions(cli_files[".glb"], npz["joints"].astype(np.float64), float(npz["fps"]), tmp_path)


def fake_blender(tmp_path: Path, monkeypatch, exit_code: int, said: str) -> None:
    """A `blender` on PATH that prints `said` and exits with `exit_code` (the probe's view of a real one)."""
    script = tmp_path / "bin" / "blender"
    script.parent.mkdir()
    script.write_text(f"#!/bin/sh\necho '{said}'\nexit {exit_code}\n")
    script.chmod(0o755)
    monkeypatch.setenv("PATH", f"{script.parent}{os.pathsep}{os.environ.get('PATH', '')}")
    blender_gltf_problem.cache_clear()


def test_a_blender_whose_gltf_importer_cannot_load_is_a_skip_with_the_reason(tmp_path, monkeypatch):
    fake_blender(tmp_path, monkeypatch, 1, "glTF importer cannot load: ModuleNotFoundError: No module named numpy")
    try:
        problem = blender_gltf_problem()
        assert problem.startswith("blender is present but its glTF importer cannot load (glTF importer cannot load: "
                                  "ModuleNotFoundError: No module named numpy)")
        with pytest.raises(pytest.skip.Exception, match="glTF importer cannot load"):
            blender_joint_positions(tmp_path / "x.glb", 30.0, tmp_path)
        (tmp_path / "ok").mkdir()
        fake_blender(tmp_path / "ok", monkeypatch, 0, "Blender 3.4")
        assert blender_gltf_problem() is None
    finally:
        blender_gltf_problem.cache_clear()
