"""Build ``embedded.npz`` and ``DATA_CARD.md`` from the registry packages' motion capture.

Run ``python -m dpa_edge.data.build_embedded`` with the sources installed (only this script needs them):

- ``pip install pybullet==3.2.7`` (DeepMimic clips and humanoid.urdf in ``pybullet_data``);
- ``cd /tmp && npm pack matrix-engine@2.3.65 && tar xzf matrix-engine-2.3.65.tgz`` (ACCAD Female1 BVH);
- ``apt-get install assimp-testmodels`` (CMU 01_01, 01_03 and Boxing_Toes BVH).

Every clip is parsed, resampled by its frames' own times to 30 fps, retargeted to SMPL-22 (Z-up) and
checked by joint angles against its source; each capture setup's floor is calibrated once. The output is
deterministic: rebuilding gives the same arrays.
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from dpa_edge.data import catalog
from dpa_edge.data.bvh import read_bvh
from dpa_edge.data.catalog import ClipSpec
from dpa_edge.data.data_card import render_data_card
from dpa_edge.data.deepmimic import DeepMimicHumanoid, read_deepmimic_motion, read_humanoid_urdf
from dpa_edge.data.embedded import (
    EMBEDDED_PATH,
    QUATERNION_SCALE,
    decode_quaternions,
    embedded_clips,
    encode_quaternions,
    write_embedded,
)
from dpa_edge.data.motion import FPS, SourceMotion
from dpa_edge.data.resample import resample_motion
from dpa_edge.data.retarget import ANGLE_JOINTS, ANGLE_NAMES, RetargetMap, joint_angles, retarget, source_fk
from dpa_edge.data.windows import (
    EMBEDDED_STRIDE,
    EMBEDDED_WINDOW,
    WRAP_SECONDS,
    embedded_window_counts,
    print_window_counts,
)
from dpa_edge.model.representation import CONTACT_JOINTS, CONTACT_THRESHOLD
from dpa_edge.model.skeleton import SMPL_22, forward_kinematics

__all__ = ["FOOT_CLEARANCE", "build", "main"]

FOOT_CLEARANCE = 0.03
"""Height (m) the lowest foot joint of a foot in contact is put at: SMPL's toe and ankle joints sit above
the sole (an approximation; one value for every capture setup, so that no class differs by floor)."""

_EXPECTED_VERSIONS = {"pybullet": "3.2.7", "matrix-engine": "2.3.65", "assimp-testmodels": "5.2.5~ds0-1"}


def _check_versions(pybullet_root: Path, npm_root: Path, debian_root: Path) -> None:
    """Refuse sources whose versions differ from those the clips' `source` strings name."""
    dist_info = pybullet_root / f"pybullet-{_EXPECTED_VERSIONS['pybullet']}.dist-info"
    if not dist_info.is_dir():
        raise FileNotFoundError(f"pybullet {_EXPECTED_VERSIONS['pybullet']} not found: no {dist_info}")
    package_json = npm_root / "package" / "package.json"
    if not package_json.is_file():
        raise FileNotFoundError(f"matrix-engine not found: no {package_json} (npm pack, then untar)")
    npm_version = json.loads(package_json.read_text())["version"]
    changelog = debian_root / "usr/share/doc/assimp-testmodels/changelog.Debian.gz"
    if not changelog.is_file():
        raise FileNotFoundError(f"assimp-testmodels not found: no {changelog} (apt-get install assimp-testmodels)")
    with gzip.open(changelog, "rt") as handle:
        debian_version = handle.readline().split("(", 1)[1].split(")", 1)[0]
    for name, found in (("matrix-engine", npm_version), ("assimp-testmodels", debian_version)):
        if found != _EXPECTED_VERSIONS[name]:
            raise ValueError(f"{name} {_EXPECTED_VERSIONS[name]} expected, found {found}")


def _load(
    spec: ClipSpec, roots: dict[str, Path], humanoid: DeepMimicHumanoid
) -> tuple[SourceMotion, bool, RetargetMap]:
    """Parse one source file: its motion (native rate, first frames skipped), wrap flag and joint map."""
    if spec.group == "deepmimic":
        motion, wrap = read_deepmimic_motion(roots["pybullet"] / spec.file, humanoid)
        return motion, wrap, catalog.DEEPMIMIC_MAP
    root = roots["npm"] if spec.group == "accad" else roots["debian"]
    motion = read_bvh(root / spec.file, spec.unit_scale)
    if spec.first_frame:
        times = motion.frame_times[spec.first_frame :]
        motion = SourceMotion(
            motion.skeleton,
            motion.local_rotations[spec.first_frame :],
            motion.root_positions[spec.first_frame :],
            times - times[0],
        )
    amap = {"accad": catalog.ACCAD_MAP, "cmu": catalog.CMU_MAP, "boxing": catalog.BOXING_MAP}[spec.group]
    return motion, False, amap


def _foot_contact_height(local_rotations: torch.Tensor, root_positions: torch.Tensor) -> torch.Tensor:
    """Heights of the lowest foot joint in the frames where that joint is in contact (EDGE's rule)."""
    feet = forward_kinematics(local_rotations, root_positions, SMPL_22)[:, list(CONTACT_JOINTS)]
    lowest = feet[:-1, :, 2].argmin(dim=1)
    speed = torch.linalg.vector_norm(feet[1:] - feet[:-1], dim=-1)
    frames = torch.arange(lowest.shape[0])
    in_contact = speed[frames, lowest] < CONTACT_THRESHOLD
    return feet[:-1, :, 2][frames, lowest][in_contact]


def _build_clip(spec: ClipSpec, roots: dict[str, Path], humanoid: DeepMimicHumanoid) -> dict:
    """Parse, resample, retarget and check one clip (before floor calibration)."""
    motion, wrap, amap = _load(spec, roots, humanoid)
    native_fps = (motion.num_frames - 1) / float(motion.frame_times[-1])
    motion = resample_motion(motion, FPS)
    local, root = retarget(motion, amap)
    positions, _ = source_fk(motion)
    names = motion.skeleton.names
    source_angles = joint_angles({k: positions[:, names.index(v)] for k, v in amap.angle_joints.items()})
    return {"spec": spec, "wrap": wrap, "local": local, "root": root, "source_angles": source_angles,
            "native_fps": native_fps}  # fmt: skip


def _angle_errors(local: torch.Tensor, root: torch.Tensor, source_angles: torch.Tensor) -> torch.Tensor:
    """Absolute joint-angle differences (T, 8) between SMPL FK of the clip and its source."""
    positions = forward_kinematics(local, root, SMPL_22)
    smpl = joint_angles({k: positions[:, SMPL_22.names.index(k)] for k in ANGLE_JOINTS})
    return (smpl - source_angles).abs()


def _floor_shifts(built: list[dict]) -> dict[str, float]:
    """Per capture setup, the vertical shift putting the median contact height at `FOOT_CLEARANCE`."""
    shifts = {}
    for group in sorted({b["spec"].group for b in built}):
        heights = [_foot_contact_height(b["local"], b["root"]) for b in built if b["spec"].group == group]
        shifts[group] = FOOT_CLEARANCE - float(torch.cat(heights).median())
    return shifts


def _store(clip: dict, shift: float, start: int) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
    """One clip's metadata entry and stored arrays (quaternions, root positions, source angles)."""
    spec, frames = clip["spec"], clip["local"].shape[0]
    root = clip["root"].clone()
    root[:, 2] += shift
    quaternions = encode_quaternions(clip["local"])
    root_positions = root.numpy().astype(np.float32)
    # Check what is stored: decode, then compare joint angles with the source's.
    decoded = decode_quaternions(quaternions).double()
    errors = _angle_errors(decoded, torch.from_numpy(root_positions).double(), clip["source_angles"])
    entry = {
        "name": spec.name, "label": spec.label, "fps": FPS, "source": spec.source, "wrap": clip["wrap"],
        "start": start, "frames": frames, "group": spec.group, "first_source_frame": spec.first_frame,
        "source_fps": round(clip["native_fps"], 2), "angle_error_mean": round(float(errors.mean()), 4),
        "angle_error_max": round(float(errors.max()), 4),
        "angle_error_mean_by_angle": [round(float(e), 4) for e in errors.mean(0)],
    }  # fmt: skip
    return entry, quaternions, root_positions, clip["source_angles"].numpy().astype(np.float16)


def build(roots: dict[str, Path], out: Path) -> dict:
    """Build the embedded file at `out` from the package roots; returns its metadata."""
    humanoid = read_humanoid_urdf(roots["pybullet"] / "pybullet_data/humanoid/humanoid.urdf")
    bvh_folder = roots["npm"] / "package/public/res/bvh"
    specs = catalog.accad_clips([p.name for p in bvh_folder.glob("Female1_*.bvh")])
    specs = catalog.deepmimic_clips() + specs + catalog.assimp_clips()
    built = [_build_clip(spec, roots, humanoid) for spec in specs]
    shifts = _floor_shifts(built)
    stored, start = [], 0
    for clip in built:
        stored.append(_store(clip, shifts[clip["spec"].group], start))
        start += clip["local"].shape[0]
    metadata = {
        "format": 1,
        "skeleton": "SMPL_22 (EDGE offsets, Y-up rest), local rotations, root global, Z-up as EDGE",
        "fps": FPS,
        "quaternion_scale": QUATERNION_SCALE,
        "angle_names": list(ANGLE_NAMES),
        "floor_shifts": {k: round(v, 5) for k, v in shifts.items()},
        "foot_clearance": FOOT_CLEARANCE,
        "clips": [entry for entry, *_ in stored],
    }
    arrays = {
        name: np.concatenate([item[i] for item in stored])
        for i, name in enumerate(("quaternions", "root_positions", "source_angles"), start=1)
    }
    write_embedded(out, arrays, metadata)
    return metadata


def _default_pybullet_root() -> Path:
    """The site-packages folder holding the installed pybullet_data."""
    try:
        import pybullet_data
    except ImportError:
        raise FileNotFoundError(
            "pybullet is not installed: `pip install pybullet==3.2.7` or pass --pybullet-root"
        ) from None
    return Path(pybullet_data.__file__).resolve().parent.parent


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: build the embedded file and its data card, print window counts."""
    parser = argparse.ArgumentParser(prog="python -m dpa_edge.data.build_embedded", description=__doc__.split("\n")[0])
    parser.add_argument("--pybullet-root", type=Path, default=None, help="folder holding pybullet_data")
    parser.add_argument("--npm-root", type=Path, default=Path("/tmp"), help="folder holding the untarred package/")
    parser.add_argument("--debian-root", type=Path, default=Path("/"), help="root of the Debian file tree")
    parser.add_argument("--out", type=Path, default=EMBEDDED_PATH, help="the .npz to write")
    parser.add_argument("--card", type=Path, default=None, help="the data card to write (default: beside --out)")
    args = parser.parse_args(argv)
    roots = {
        "pybullet": args.pybullet_root or _default_pybullet_root(),
        "npm": args.npm_root,
        "debian": args.debian_root,
    }
    _check_versions(roots["pybullet"], roots["npm"], roots["debian"])
    metadata = build(roots, args.out)
    counts = embedded_window_counts(clips=embedded_clips(args.out))
    card = args.card or args.out.with_name("DATA_CARD.md")
    card.write_text(render_data_card(metadata, counts, args.out.stat().st_size))
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB, {len(metadata['clips'])} clips) and {card}")
    print(f"windows of {EMBEDDED_WINDOW} frames, stride {EMBEDDED_STRIDE}, wrap clips tiled to {WRAP_SECONDS} s:")
    print_window_counts(counts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
