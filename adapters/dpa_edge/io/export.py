"""Motion files: NumPy archives, AIST++ / EDGE pickles, BVH for Blender, binary glTF, and GIF / MP4 videos.

Every writer goes through `atomic_output`: the file is written under a temporary name in the target
directory and renamed at the end, so a failed run never leaves a partial file behind.

Frames: the motion is Z-up (EDGE's convention, the root rotation carrying the Y-up -> Z-up turn, the rest
offsets Y-up). The pickle keeps that frame, as EDGE writes it; the BVH and the glTF (`dpa_edge.io.gltf`) are
turned back to Y-up, the frame BVH readers such as Blender's importer expect and the one glTF prescribes.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np
import torch

from dpa_edge.io.gltf import glb_bytes, gltf_document
from dpa_edge.model.assembly import AssembledMotion
from dpa_edge.model.rotations import matrix_to_axis_angle
from dpa_edge.model.skeleton import SMPL_24, Skeleton, forward_kinematics, skeleton_for_joints

__all__ = [
    "BVH_ROTATION_ORDER",
    "GLTF_EXTENSIONS",
    "MOTION_EXTENSIONS",
    "SUPPORTED_EXTENSIONS",
    "VIDEO_EXTENSIONS",
    "atomic_output",
    "bvh_joint_order",
    "bvh_text",
    "check_extension",
    "matrix_to_euler",
    "mp4_available",
    "pad_to_smpl_24",
    "smpl_pickle_arrays",
    "write_bvh",
    "write_glb",
    "write_motion",
    "write_npz",
    "write_pkl",
    "write_video",
    "z_up_to_y_up_matrix",
]

MOTION_EXTENSIONS = (".npz", ".pkl", ".bvh")
VIDEO_EXTENSIONS = (".gif", ".mp4")
GLTF_EXTENSIONS = (".glb",)
"""A skinned, animated scene (`write_glb`); `write_motion` writes it too, the demo does not."""
SUPPORTED_EXTENSIONS = MOTION_EXTENSIONS + VIDEO_EXTENSIONS + GLTF_EXTENSIONS

BVH_ROTATION_ORDER = "ZXY"
"""Euler channel order of the BVH files: ``R = Rz @ Rx @ Ry`` (the channels' listed order, as CMU's files)."""

_END_SITE_FRACTION = 0.5  # a leaf's end site extends its bone by this fraction of its own offset


def check_extension(path: str | Path) -> str:
    """The lower-case extension of `path`, or a ValueError listing the supported ones."""
    extension = Path(path).suffix.lower()
    if extension not in SUPPORTED_EXTENSIONS:
        found = f"{extension!r}" if extension else "no extension"
        raise ValueError(
            f"unsupported output file {str(path)!r} ({found}); use one of: {', '.join(SUPPORTED_EXTENSIONS)}"
        )
    return extension


@contextlib.contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path` (same extension); rename it to `path` if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(handle)
    try:
        yield Path(temporary)
        os.chmod(temporary, 0o666 & ~_umask())  # mkstemp's 0600 -> what a plain open() would give
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)


def _umask() -> int:
    """The process's file-creation mask (reading it means setting it; it is restored at once)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _numpy(tensor: torch.Tensor) -> np.ndarray:
    """A float32 NumPy copy of `tensor`."""
    return tensor.detach().cpu().to(torch.float32).numpy()


def write_npz(path: str | Path, motion: AssembledMotion, extras: Mapping[str, object] | None = None) -> Path:
    """Save the motion (features, rotations, root, joints, fps) plus `extras` as a NumPy ``.npz``.

    Arrays load without pickle: strings become NumPy unicode arrays.
    """
    arrays = {
        "features": _numpy(motion.features),
        "rotations": _numpy(motion.rotations),
        "root": _numpy(motion.root),
        "joints": _numpy(motion.joints),
        "fps": np.asarray(motion.fps),
    }
    for name, value in (extras or {}).items():
        if name in arrays:
            raise ValueError(f"`extras` must not redefine the motion's own array {name!r}")
        arrays[name] = _numpy(value) if isinstance(value, torch.Tensor) else np.asarray(value)
    with atomic_output(path) as temporary, open(temporary, "wb") as handle:
        np.savez_compressed(handle, **arrays)
    return Path(path)


def pad_to_smpl_24(rotations: torch.Tensor) -> torch.Tensor:
    """Local rotations (..., J, 3, 3) of SMPL_22 or SMPL_24, padded with identity hands to 24 joints."""
    joints = rotations.shape[-3]
    skeleton_for_joints(joints)  # only 22 or 24 joints are SMPL
    eye = torch.eye(3, dtype=rotations.dtype, device=rotations.device)
    hands = eye.expand(*rotations.shape[:-3], SMPL_24.num_joints - joints, 3, 3)
    return torch.cat((rotations, hands), dim=-3)


def smpl_pickle_arrays(motion: AssembledMotion) -> dict[str, np.ndarray]:
    """EDGE's / AIST++'s layout: ``smpl_poses`` (T, 72) axis-angle, ``smpl_trans`` (T, 3), ``full_pose`` (T, 24, 3).

    All three are in the motion's Z-up frame, as EDGE writes them; a 22-joint motion gets identity hands.
    """
    rotations = pad_to_smpl_24(motion.rotations)
    poses = matrix_to_axis_angle(rotations).flatten(-2)
    return {
        "smpl_poses": _numpy(poses),
        "smpl_trans": _numpy(motion.root),
        "full_pose": _numpy(forward_kinematics(rotations, motion.root, SMPL_24)),
    }


def write_pkl(path: str | Path, motion: AssembledMotion) -> Path:
    """Save `smpl_pickle_arrays` with the standard `pickle` (plain NumPy arrays in a dict)."""
    with atomic_output(path) as temporary, open(temporary, "wb") as handle:
        pickle.dump(smpl_pickle_arrays(motion), handle, protocol=pickle.HIGHEST_PROTOCOL)
    return Path(path)


def z_up_to_y_up_matrix(dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """The (3, 3) rotation mapping Z-up points to Y-up: (x, y, z) -> (x, z, -y)."""
    return torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]], dtype=dtype)


def matrix_to_euler(matrix: torch.Tensor) -> torch.Tensor:
    """Decompose rotations (..., 3, 3) as ``Rz(a) @ Rx(b) @ Ry(c)``: angles (..., 3) = (a, b, c) in radians.

    ``b = asin(R21)``, ``a = atan2(-R01, R11)``, ``c = atan2(-R20, R22)``; at gimbal lock (``|R21| = 1``)
    ``c = 0`` and ``a = atan2(R10, R00)``.
    """
    b = torch.asin(matrix[..., 2, 1].clamp(-1.0, 1.0))
    locked = matrix[..., 2, 1].abs() > 1.0 - 1e-9
    a = torch.where(locked, torch.atan2(matrix[..., 1, 0], matrix[..., 0, 0]),
                    torch.atan2(-matrix[..., 0, 1], matrix[..., 1, 1]))  # fmt: skip
    c = torch.where(locked, torch.zeros_like(b), torch.atan2(-matrix[..., 2, 0], matrix[..., 2, 2]))
    return torch.stack((a, b, c), dim=-1)


def _children(skeleton: Skeleton) -> dict[int, list[int]]:
    """Each joint's children, in joint order."""
    children: dict[int, list[int]] = {j: [] for j in range(skeleton.num_joints)}
    for joint, parent in enumerate(skeleton.parents[1:], start=1):
        children[parent].append(joint)
    return children


def bvh_joint_order(skeleton: Skeleton) -> list[int]:
    """The joints in BVH order (depth first from the root), the order of the MOTION section's channels."""
    children, order = _children(skeleton), []

    def visit(joint: int) -> None:
        order.append(joint)
        for child in children[joint]:
            visit(child)

    visit(0)
    return order


def _bvh_hierarchy(skeleton: Skeleton) -> list[str]:
    """The HIERARCHY lines of `skeleton`: one ROOT with 6 channels, 3 rotation channels per joint."""
    children = _children(skeleton)
    rotation_channels = " ".join(f"{axis}rotation" for axis in BVH_ROTATION_ORDER)
    lines = ["HIERARCHY"]

    def visit(joint: int, depth: int) -> None:
        pad = "\t" * depth
        offset = skeleton.offsets[joint] if joint else (0.0, 0.0, 0.0)
        if joint == 0:
            lines.append(f"ROOT {skeleton.names[0]}")
        else:
            lines.append(f"{pad}JOINT {skeleton.names[joint]}")
        lines.extend([f"{pad}{{", f"{pad}\tOFFSET {_floats(offset)}"])
        position_channels = "Xposition Yposition Zposition " if joint == 0 else ""
        count = 6 if joint == 0 else 3
        lines.append(f"{pad}\tCHANNELS {count} {position_channels}{rotation_channels}")
        for child in children[joint]:
            visit(child, depth + 1)
        if not children[joint]:
            end = [_END_SITE_FRACTION * v for v in offset]
            lines.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {_floats(end)}", f"{pad}\t}}"])
        lines.append(f"{pad}}}")

    visit(0, 0)
    return lines


def _floats(values: Sequence[float]) -> str:
    """Space-separated numbers with 6 decimals."""
    return " ".join(f"{float(v):.6f}" for v in values)


def _y_up(motion: AssembledMotion) -> tuple[torch.Tensor, torch.Tensor]:
    """The motion's local rotations (T, J, 3, 3) and root (T, 3) in Y-up, float64: only the root is turned."""
    rotations = motion.rotations.detach().cpu().to(torch.float64)
    to_y_up = z_up_to_y_up_matrix()
    local = torch.cat((to_y_up @ rotations[:, :1], rotations[:, 1:]), dim=1)
    return local, motion.root.detach().cpu().to(torch.float64) @ to_y_up.T


def bvh_text(motion: AssembledMotion, skeleton: Skeleton | None = None) -> str:
    """The motion as BVH text: SMPL hierarchy with its rest offsets, Y-up, metres, `BVH_ROTATION_ORDER` Eulers.

    The Z-up root (orientation and translation) is turned back to Y-up; the other joints' local rotations
    are unchanged, so the BVH's joint positions are the motion's FK positions mapped (x, y, z) -> (x, z, -y).
    Angles are unwrapped over time, so players interpolate without 360-degree flips.
    """
    local, root = _y_up(motion)
    skeleton = skeleton_for_joints(local.shape[-3]) if skeleton is None else skeleton
    angles = np.unwrap(matrix_to_euler(local).numpy(), axis=0)  # (T, J, 3) radians, order of BVH_ROTATION_ORDER
    angles = angles[:, bvh_joint_order(skeleton)]
    values = np.concatenate((root.numpy(), np.degrees(angles).reshape(len(angles), -1)), axis=1)
    lines = _bvh_hierarchy(skeleton)
    lines += ["MOTION", f"Frames: {len(values)}", f"Frame Time: {1.0 / motion.fps:.8f}"]
    lines += [_floats(row) for row in values]
    return "\n".join(lines) + "\n"


def write_bvh(path: str | Path, motion: AssembledMotion, skeleton: Skeleton | None = None) -> Path:
    """Save `bvh_text` of the motion."""
    text = bvh_text(motion, skeleton)
    with atomic_output(path) as temporary:
        temporary.write_text(text)
    return Path(path)


def write_glb(path: str | Path, motion: AssembledMotion, skeleton: Skeleton | None = None) -> Path:
    """Save the motion as binary glTF 2.0: joint nodes, a skinned figure, one animation (`dpa_edge.io.gltf`).

    As in the BVH, the Z-up root is turned back to Y-up and the other local rotations are kept, so the
    joint nodes' world positions are the motion's FK positions mapped (x, y, z) -> (x, z, -y), in metres.
    """
    local, root = _y_up(motion)
    skeleton = skeleton_for_joints(local.shape[-3]) if skeleton is None else skeleton
    document, binary = gltf_document(local.numpy(), root.numpy(), motion.fps, skeleton, name=Path(path).stem)
    data = glb_bytes(document, binary)
    with atomic_output(path) as temporary:
        temporary.write_bytes(data)
    return Path(path)


def mp4_available() -> bool:
    """Whether imageio can write MP4 (imageio-ffmpeg and its ffmpeg binary are present)."""
    try:
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return False
    return True


def write_video(path: str | Path, frames: Sequence[np.ndarray], fps: float) -> Path:
    """Save RGB frames (H, W, 3) uint8 as ``.mp4`` (H.264 through imageio-ffmpeg) or ``.gif`` (Pillow).

    MP4 frame sizes should be multiples of 16 (the renderer's are).
    """
    import imageio.v2 as imageio

    extension = Path(path).suffix.lower()
    if extension not in VIDEO_EXTENSIONS:
        raise ValueError(f"a video must end in one of {', '.join(VIDEO_EXTENSIONS)}, got {str(path)!r}")
    if not frames:
        raise ValueError("no frames to write")
    if extension == ".mp4" and not mp4_available():
        raise ValueError("writing MP4 needs imageio-ffmpeg (pip install imageio-ffmpeg); use a .gif instead")
    with atomic_output(path) as temporary:
        if extension == ".mp4":
            writer = imageio.get_writer(temporary, fps=fps, codec="libx264", pixelformat="yuv420p",
                                        macro_block_size=16, ffmpeg_log_level="error")  # fmt: skip
        else:
            duration = 10 * max(1, round(100 / fps))  # GIF stores centiseconds: round, don't truncate
            writer = imageio.get_writer(temporary, mode="I", duration=duration, loop=0)
        with writer:
            for frame in frames:
                writer.append_data(frame)
    return Path(path)


def write_motion(path: str | Path, motion: AssembledMotion, extras: Mapping[str, object] | None = None) -> Path:
    """Save the motion as a ``.npz`` (with `extras`), ``.pkl``, ``.bvh`` or ``.glb`` file, chosen by the extension."""
    extension = check_extension(path)
    if extension == ".npz":
        return write_npz(path, motion, extras)
    if extension == ".pkl":
        return write_pkl(path, motion)
    if extension == ".bvh":
        return write_bvh(path, motion)
    if extension == ".glb":
        return write_glb(path, motion)
    raise ValueError(f"{str(path)!r} is a video: render it with `dpa_edge.io.render` and `write_video`")
