import json
import math
from pathlib import Path

import pytest
import torch

from dpa_edge.data.bvh import parse_bvh, read_bvh
from dpa_edge.data.deepmimic import (
    DEEPMIMIC_FRAME_JOINTS,
    DeepMimicHumanoid,
    parse_deepmimic_motion,
    read_deepmimic_motion,
    read_humanoid_urdf,
)
from dpa_edge.data.retarget import source_fk
from dpa_edge.model.skeleton import Skeleton

_BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 10 90 5
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Arm
  {
    OFFSET 0 10 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 20 0 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0083333
1 100 2 90 90 0 0 0 0
0 100 0 0 0 0 0 0 90
"""


def test_bvh_hierarchy_units_and_frame_time():
    motion = parse_bvh(_BVH, unit_scale=0.01)
    assert motion.skeleton.names == ("Hips", "Arm", "Arm_End")
    assert motion.skeleton.parents == (-1, 0, 1)
    assert motion.skeleton.offsets[1] == pytest.approx((0.0, 0.1, 0.0))
    assert motion.skeleton.offsets[2] == pytest.approx((0.2, 0.0, 0.0))
    torch.testing.assert_close(motion.frame_times, torch.tensor([0.0, 0.0083333], dtype=torch.float64))
    # Position channels replace the root OFFSET (they are not added to it).
    torch.testing.assert_close(motion.root_positions[0], torch.tensor([0.01, 1.0, 0.02], dtype=torch.float64))


def test_bvh_rotation_channels_compose_in_listed_order():
    motion = parse_bvh(_BVH, unit_scale=0.01)
    positions, _ = source_fk(motion)
    # Frame 0: root "Zrotation 90 Xrotation 90" = Rz(90) @ Rx(90) maps the Arm's +y offset to +z.
    arm = positions[0, 1] - positions[0, 0]
    torch.testing.assert_close(arm, torch.tensor([0.0, 0.0, 0.1], dtype=torch.float64), atol=1e-12, rtol=0)
    # Frame 1: the Arm's own "Zrotation 90" (its third channel) turns the End Site's +x into +y.
    tip = positions[1, 2] - positions[1, 1]
    torch.testing.assert_close(tip, torch.tensor([0.0, 0.2, 0.0], dtype=torch.float64), atol=1e-12, rtol=0)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("Frames: 2", "Frames: 3"), "declared but only 2"),
        (("0 100 0 0 0 0 0 0 90", "0 100 0 0 0 0 0 0"), "frame 1 has 8 values"),
        (("Frame Time: 0.0083333", "Frame Time: 0"), "positive number of seconds"),
        (("CHANNELS 3 Xrotation", "CHANNELS 3 Wrotation"), "unknown channels"),
        (("Frame Time: 0.0083333\n", ""), "MOTION section must start"),
        (("MOTION", "M0TION"), "not a BVH file"),
    ],
)
def test_bvh_errors_name_the_problem(change, message):
    with pytest.raises(ValueError, match=message):
        parse_bvh(_BVH.replace(*change))


def test_bvh_extra_frame_lines_are_kept_and_missing_file_is_named(tmp_path):
    extra = _BVH + "0 100 0 0 0 0 0 0 45\n"
    assert parse_bvh(extra).num_frames == 3
    with pytest.raises(FileNotFoundError, match="nope.bvh"):
        read_bvh(tmp_path / "nope.bvh")
    with pytest.raises(ValueError, match="unit_scale"):
        parse_bvh(_BVH, unit_scale=0.0)


_URDF = """<robot name="h">
<link name="base"/><link name="root"/><link name="chest"/><link name="knee"/>
<joint name="root" type="fixed"><parent link="base"/><child link="root"/><origin xyz="0 0 0"/></joint>
<joint name="chest" type="spherical"><parent link="root"/><child link="chest"/><origin xyz="0 0.8 0"/></joint>
<joint name="knee" type="revolute"><parent link="root"/><child link="knee"/><origin xyz="0 -1.6 0"/>
<axis xyz="0 0 1"/></joint>
</robot>"""


def _humanoid(tmp_path: Path):
    path = tmp_path / "h.urdf"
    path.write_bytes(_URDF.encode() + b"\x00" * 64)  # as the shipped file: NUL bytes after the XML
    return read_humanoid_urdf(path, global_scaling=0.25)


def test_urdf_offsets_are_scaled_and_hinges_read(tmp_path):
    humanoid = _humanoid(tmp_path)
    assert humanoid.skeleton.names == ("root", "chest", "knee")
    assert humanoid.skeleton.offsets[1] == pytest.approx((0.0, 0.2, 0.0))
    assert humanoid.skeleton.offsets[2] == pytest.approx((0.0, -0.4, 0.0))
    assert humanoid.hinge_axes == {"knee": (0.0, 0.0, 1.0)}


def _frames(durations):
    # 44 numbers: duration, root position, root quaternion (x2 to test normalising), then 12 joints.
    base = [0.0, 0.1, 0.9, 0.2, 2.0, 0.0, 0.0, 0.0]
    quaternion = [1.0, 0.0, 0.0, 0.0]
    base += quaternion * 3 + [0.0] + quaternion * 2 + [0.0] + quaternion + [0.0] + quaternion * 2 + [0.0]
    return [[d] + base[1:] for d in durations]


def _dm_humanoid():
    names = ("root", *DEEPMIMIC_FRAME_JOINTS)
    skeleton = Skeleton(names, (-1,) + (0,) * len(DEEPMIMIC_FRAME_JOINTS), ((0.0, 0.0, 0.0),) * len(names))
    hinges = {n: (0.0, 0.0, 1.0) for n in names if n.endswith(("knee", "elbow"))}
    return DeepMimicHumanoid(skeleton, hinges)


def test_deepmimic_frames_durations_and_normalised_quaternions():
    humanoid = _dm_humanoid()
    names = humanoid.skeleton.names
    frames = _frames([0.0625, 0.03, 0.0])
    knee_column = 8 + 4 * 3  # after the root and the chest, neck and right_hip quaternions
    frames[1][knee_column] = -math.pi / 2
    motion, wraps = parse_deepmimic_motion({"Loop": "wrap", "Frames": frames}, humanoid)
    assert wraps
    torch.testing.assert_close(motion.frame_times, torch.tensor([0.0, 0.0625, 0.0925], dtype=torch.float64))
    torch.testing.assert_close(motion.local_rotations[0, 0], torch.eye(3, dtype=torch.float64))
    knee = motion.local_rotations[1, names.index("right_knee")]
    expected = torch.tensor([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    torch.testing.assert_close(knee, expected, atol=1e-12, rtol=0)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"Frames": []}, "missing key 'Loop'"),
        ({"Loop": "sometimes", "Frames": []}, "'Loop' must be one of"),
        ({"Loop": "none", "Frames": [[0.1] * 43]}, "44-number frames"),
        ({"Loop": "none", "Frames": _frames([0.03, 0.0, 0.03])}, "frame 1 has duration 0.0"),
    ],
)
def test_deepmimic_errors(data, message):
    with pytest.raises(ValueError, match=message):
        parse_deepmimic_motion(data, _dm_humanoid())


def test_deepmimic_needs_the_humanoid_joints(tmp_path):
    with pytest.raises(ValueError, match="lacks the DeepMimic joints"):
        parse_deepmimic_motion({"Loop": "none", "Frames": _frames([0.03, 0.0])}, _humanoid(tmp_path))


def test_deepmimic_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="walk.txt"):
        read_deepmimic_motion(tmp_path / "walk.txt", _humanoid(tmp_path))
    with pytest.raises(FileNotFoundError, match="missing.urdf"):
        read_humanoid_urdf(tmp_path / "missing.urdf")


def test_real_humanoid_urdf_matches_facts():
    pybullet_data = pytest.importorskip("pybullet_data")
    root = Path(pybullet_data.getDataPath())
    humanoid = read_humanoid_urdf(root / "humanoid/humanoid.urdf")
    offsets = dict(zip(humanoid.skeleton.names, humanoid.skeleton.offsets))
    assert offsets["chest"] == pytest.approx((0.0, 0.236151, 0.0))
    assert offsets["right_hip"] == pytest.approx((0.0, 0.0, 0.084887))
    assert offsets["left_shoulder"] == pytest.approx((-0.02405, 0.2435, -0.18311))
    assert offsets["left_wrist"] == pytest.approx((0.0, -0.258947, 0.0))
    assert humanoid.skeleton.num_joints == 15
    motion, wraps = read_deepmimic_motion(root / "data/motions/humanoid3d_roll.txt", humanoid)
    assert wraps and motion.num_frames == 121
    assert json.loads((root / "data/motions/humanoid3d_kick.txt").read_text())["Loop"] == "none"
