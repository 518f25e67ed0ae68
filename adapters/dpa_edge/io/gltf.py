"""Binary glTF 2.0 (``.glb``) of a skeletal motion, written with NumPy, `struct` and `json` only.

The file holds one scene:

- one node per joint, named after the skeleton's joints and nested as its tree; a joint's rest translation is
  its offset from the parent (the root's is zero) and its rest rotation is the identity, which is the bind pose;
- a skin over those nodes (``inverseBindMatrices``: the inverse of each joint's bind-pose world matrix, a pure
  translation) and a mesh node skinned to it: a small cube at every joint and a thin box along every bone, each
  vertex weighted fully to one joint (a cube to its joint, a bone to the parent joint, which is what turns it),
  so that viewers which only draw meshes show a moving figure;
- one animation, LINEAR: a rotation channel (unit quaternions ``x, y, z, w``) per joint and a translation
  channel on the root, keyed at ``frame / fps`` seconds.

The encoder expects the motion already in glTF's frame (Y-up, metres, right-handed): `dpa_edge.io.export`
turns the project's Z-up motion into it as it does for BVH.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Sequence

import numpy as np
import torch

from dpa_edge.model.rotations import matrix_to_quaternion
from dpa_edge.model.skeleton import Skeleton

__all__ = ["GLB_MAGIC", "GLB_VERSION", "JOINT_CUBE_HALF_SIZE", "BONE_HALF_WIDTH", "glb_bytes", "gltf_document"]

GLB_MAGIC = 0x46546C67  # "glTF" read as a little-endian uint32
GLB_VERSION = 2
_CHUNK_JSON = 0x4E4F534A  # "JSON"
_CHUNK_BIN = 0x004E4942  # "BIN\0"

JOINT_CUBE_HALF_SIZE = 0.02
"""Half the edge of the cube drawn at each joint, metres."""

BONE_HALF_WIDTH = 0.01
"""Half the width of the box drawn along each bone, metres."""

# glTF enums: accessor component types and buffer-view targets.
_FLOAT, _UNSIGNED_BYTE, _UNSIGNED_SHORT, _UNSIGNED_INT = 5126, 5121, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_COMPONENT_TYPES = {np.dtype(np.float32): _FLOAT, np.dtype(np.uint8): _UNSIGNED_BYTE,
                    np.dtype(np.uint16): _UNSIGNED_SHORT, np.dtype(np.uint32): _UNSIGNED_INT}  # fmt: skip
_TYPES = {1: "SCALAR", 3: "VEC3", 4: "VEC4", 16: "MAT4"}
_MATERIAL = {"baseColorFactor": [0.8, 0.8, 0.8, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.8}


def _pad(data: bytes, fill: bytes) -> bytes:
    """`data` padded with `fill` to a multiple of 4 bytes."""
    return data + fill * (-len(data) % 4)


class _Buffer:
    """The BIN chunk under construction: one buffer view per accessor, each starting 4-byte aligned."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def accessor(self, array: np.ndarray, target: int | None = None, bounds: bool = False) -> int:
        """Append `array` (count, components) or (count,) as a new view and accessor; return the accessor index.

        `bounds` adds the per-component ``min`` / ``max`` (exactly those of the stored values).
        """
        array = np.ascontiguousarray(array)
        components = 1 if array.ndim == 1 else int(np.prod(array.shape[1:]))
        self.data += b"\0" * (-len(self.data) % 4)
        view = {"buffer": 0, "byteOffset": len(self.data), "byteLength": array.nbytes}
        if target is not None:
            view["target"] = target
        self.data += array.astype(array.dtype.newbyteorder("<"), copy=False).tobytes()
        self.views.append(view)
        accessor = {"bufferView": len(self.views) - 1, "componentType": _COMPONENT_TYPES[array.dtype],
                    "count": int(array.shape[0]), "type": _TYPES[components]}  # fmt: skip
        if bounds:
            flat = array.reshape(len(array), components)
            accessor["min"] = [_number(v) for v in flat.min(axis=0)]
            accessor["max"] = [_number(v) for v in flat.max(axis=0)]
        self.accessors.append(accessor)
        return len(self.accessors) - 1


def _number(value: np.generic) -> float | int:
    """A JSON number that reads back as exactly `value` (float32 values are exact doubles)."""
    return int(value) if np.issubdtype(type(value), np.integer) else float(value)


def _box(center: np.ndarray, axes: np.ndarray, half: Sequence[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A box: 24 positions and normals (4 per face, flat shading) and 36 counter-clockwise triangle indices.

    `axes` (3, 3) holds the box's unit axes as columns (a right-handed frame), `half` its half extents.
    """
    positions, normals, indices = [], [], []
    for k in range(3):
        for sign in (1.0, -1.0):
            u, v = (k + 1) % 3, (k + 2) % 3
            if sign < 0:
                u, v = v, u  # keep the winding counter-clockwise seen from outside
            normal = sign * axes[:, k]
            face = center + normal * half[k]
            start = len(positions)
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                positions.append(face + a * half[u] * axes[:, u] + b * half[v] * axes[:, v])
                normals.append(normal)
            indices += [start, start + 1, start + 2, start, start + 2, start + 3]
    return np.array(positions), np.array(normals), np.array(indices)


def _bone_frame(direction: np.ndarray) -> np.ndarray:
    """A right-handed orthonormal frame (columns) whose first axis is the unit `direction`."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(direction[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    side = np.cross(helper, direction)
    side /= np.linalg.norm(side)
    return np.stack((direction, side, np.cross(direction, side)), axis=1)


def _rest_positions(skeleton: Skeleton) -> np.ndarray:
    """Bind-pose world positions (J, 3): the root at the origin, every rotation the identity."""
    offsets = np.asarray(skeleton.offsets, dtype=np.float64)
    positions = np.zeros_like(offsets)
    for joint in range(1, skeleton.num_joints):
        positions[joint] = positions[skeleton.parents[joint]] + offsets[joint]
    return positions


def _figure(skeleton: Skeleton) -> dict[str, np.ndarray]:
    """The skinned figure in the bind pose: a cube per joint, a box per bone, each vertex bound to one joint."""
    rest = _rest_positions(skeleton)
    boxes = [(rest[j], np.eye(3), (JOINT_CUBE_HALF_SIZE,) * 3, j) for j in range(skeleton.num_joints)]
    for joint in range(1, skeleton.num_joints):
        parent = skeleton.parents[joint]
        bone = rest[joint] - rest[parent]
        length = float(np.linalg.norm(bone))
        if length > 1e-9:
            frame = _bone_frame(bone / length)
            boxes.append(((rest[joint] + rest[parent]) / 2, frame, (length / 2, BONE_HALF_WIDTH, BONE_HALF_WIDTH),
                          parent))  # fmt: skip
    positions, normals, indices, joints = [], [], [], []
    for center, axes, half, joint in boxes:
        p, n, i = _box(center, axes, half)
        indices.append(i + sum(len(q) for q in positions))
        positions.append(p)
        normals.append(n)
        joints.append(np.full(len(p), joint))
    count = sum(len(p) for p in positions)
    joint_ids = np.zeros((count, 4), dtype=np.uint8 if skeleton.num_joints <= 256 else np.uint16)
    joint_ids[:, 0] = np.concatenate(joints)
    weights = np.zeros((count, 4), dtype=np.float32)
    weights[:, 0] = 1.0
    index_dtype = np.uint16 if count <= np.iinfo(np.uint16).max else np.uint32
    return {"POSITION": np.concatenate(positions).astype(np.float32),
            "NORMAL": np.concatenate(normals).astype(np.float32),
            "JOINTS_0": joint_ids, "WEIGHTS_0": weights,
            "indices": np.concatenate(indices).astype(index_dtype)}  # fmt: skip


def _continuous_quaternions(quaternions: np.ndarray) -> np.ndarray:
    """Flip signs along time (axis 0) so that consecutive quaternions lie in the same hemisphere."""
    dots = np.sum(quaternions[1:] * quaternions[:-1], axis=-1)
    signs = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
    out = quaternions.copy()
    out[1:] *= signs[..., None]
    return out


def gltf_document(
    local_rotations: np.ndarray, root_positions: np.ndarray, fps: float, skeleton: Skeleton, name: str = "motion"
) -> tuple[dict, bytes]:
    """The glTF JSON and its binary buffer for a motion in glTF's frame (Y-up, metres).

    Args:
        local_rotations: (T, J, 3, 3) rotation of each joint relative to its parent (the root's is global).
        root_positions: (T, 3) root translation.
        fps: frames per second; frame ``t`` is keyed at ``t / fps`` seconds.
        skeleton: the tree, J joints, rest offsets in metres.
        name: the animation's name.

    Returns:
        ``(document, binary)``: the JSON object and the BIN chunk's bytes (4-byte aligned, the buffer's length).
    """
    local_rotations = np.asarray(local_rotations, dtype=np.float64)
    root_positions = np.asarray(root_positions, dtype=np.float64)
    frames, num_joints = local_rotations.shape[:2] if local_rotations.ndim == 4 else (0, 0)
    if local_rotations.shape != (frames, skeleton.num_joints, 3, 3) or frames < 1:
        raise ValueError(f"`local_rotations` must be (T >= 1, {skeleton.num_joints}, 3, 3), "
                         f"got {tuple(local_rotations.shape)}")  # fmt: skip
    if root_positions.shape != (frames, 3):
        raise ValueError(f"`root_positions` must be ({frames}, 3), got {tuple(root_positions.shape)}")
    if not fps > 0:
        raise ValueError(f"`fps` must be positive, got {fps}")
    buffer = _Buffer()

    nodes: list[dict] = []
    children: dict[int, list[int]] = {j: [] for j in range(num_joints)}
    for joint, parent in enumerate(skeleton.parents[1:], start=1):
        children[parent].append(joint)
    for joint in range(num_joints):
        node: dict = {"name": skeleton.names[joint]}
        if joint:
            node["translation"] = [float(v) for v in skeleton.offsets[joint]]
        if children[joint]:
            node["children"] = children[joint]
        nodes.append(node)
    mesh_node = len(nodes)
    nodes.append({"name": "figure", "mesh": 0, "skin": 0})

    rest = _rest_positions(skeleton)
    inverse_bind = np.tile(np.eye(4), (num_joints, 1, 1))
    inverse_bind[:, :3, 3] = -rest
    inverse_bind_accessor = buffer.accessor(inverse_bind.transpose(0, 2, 1).reshape(num_joints, 16)  # column-major
                                            .astype(np.float32))  # fmt: skip

    figure = _figure(skeleton)
    attributes = {key: buffer.accessor(figure[key], _ARRAY_BUFFER, bounds=key == "POSITION")
                  for key in ("POSITION", "NORMAL", "JOINTS_0", "WEIGHTS_0")}  # fmt: skip
    indices = buffer.accessor(figure["indices"], _ELEMENT_ARRAY_BUFFER)

    times = buffer.accessor((np.arange(frames, dtype=np.float64) / fps).astype(np.float32), bounds=True)
    wxyz = matrix_to_quaternion(torch.from_numpy(local_rotations)).numpy()
    xyzw = _continuous_quaternions(wxyz[..., [1, 2, 3, 0]])
    samplers, channels = [], []
    for joint in range(num_joints):
        rotation = xyzw[:, joint] / np.linalg.norm(xyzw[:, joint], axis=-1, keepdims=True)
        samplers.append({"input": times, "output": buffer.accessor(rotation.astype(np.float32)),
                         "interpolation": "LINEAR"})  # fmt: skip
        channels.append({"sampler": joint, "target": {"node": joint, "path": "rotation"}})
    samplers.append({"input": times, "output": buffer.accessor(root_positions.astype(np.float32)),
                     "interpolation": "LINEAR"})  # fmt: skip
    channels.append({"sampler": num_joints, "target": {"node": 0, "path": "translation"}})

    binary = _pad(bytes(buffer.data), b"\0")
    skin = {"name": "skeleton", "joints": list(range(num_joints)), "skeleton": 0}
    skin["inverseBindMatrices"] = inverse_bind_accessor
    primitive = {"attributes": attributes, "indices": indices, "material": 0, "mode": 4}  # 4: triangles
    material = {"name": "figure", "pbrMetallicRoughness": _MATERIAL}
    animation = {"name": name, "channels": channels, "samplers": samplers}
    animation["extras"] = {"fps": float(fps), "frames": int(frames)}
    document = {
        "asset": {"version": "2.0", "generator": "dpa_edge (dpa-guidance)"},
        "scene": 0,
        "scenes": [{"name": name, "nodes": [0, mesh_node]}],
        "nodes": nodes,
        "skins": [skin],
        "meshes": [{"name": "figure", "primitives": [primitive]}],
        "materials": [material],
        "animations": [animation],
        "accessors": buffer.accessors,
        "bufferViews": buffer.views,
        "buffers": [{"byteLength": len(binary)}],
    }
    return document, binary


def glb_bytes(document: dict, binary: bytes) -> bytes:
    """The GLB container: 12-byte header, the JSON chunk (space-padded), the BIN chunk (zero-padded)."""
    text = _pad(json.dumps(document, separators=(",", ":")).encode("utf-8"), b" ")
    binary = _pad(binary, b"\0")
    chunks = struct.pack("<II", len(text), _CHUNK_JSON) + text
    if binary:
        chunks += struct.pack("<II", len(binary), _CHUNK_BIN) + binary
    return struct.pack("<III", GLB_MAGIC, GLB_VERSION, 12 + len(chunks)) + chunks
