from pathlib import Path

import pytest
import torch

from dpa_edge.data import catalog
from dpa_edge.data.deepmimic import read_deepmimic_motion, read_humanoid_urdf
from dpa_edge.data.motion import SourceMotion
from dpa_edge.data.resample import resample_motion
from dpa_edge.data.retarget import ANGLE_JOINTS, RetargetMap, angle_errors, joint_angles, retarget, source_fk
from dpa_edge.model.rotations import axis_angle_to_matrix
from dpa_edge.model.skeleton import SMPL_22, Skeleton, forward_kinematics

# A DeepMimic-like source: faces +x, right side at +z, arms hanging down, longer legs than SMPL's.
_NAMES = (
    "pelvis", "chest", "neck", "hip_r", "knee_r", "ankle_r", "hip_l", "knee_l", "ankle_l",
    "shoulder_r", "elbow_r", "wrist_r", "shoulder_l", "elbow_l", "wrist_l",
)  # fmt: skip
_PARENTS = (-1, 0, 1, 0, 3, 4, 0, 6, 7, 1, 9, 10, 1, 12, 13)
_OFFSETS = (
    (0, 0, 0), (0, 0.3, 0), (0, 0.25, 0), (0, 0, 0.1), (0, -0.45, 0), (0, -0.45, 0), (0, 0, -0.1),
    (0, -0.45, 0), (0, -0.45, 0), (0, 0.22, 0.2), (0, -0.3, 0), (0, -0.28, 0), (0, 0.22, -0.2),
    (0, -0.3, 0), (0, -0.28, 0),
)  # fmt: skip
SOURCE = Skeleton(_NAMES, _PARENTS, tuple(tuple(float(v) for v in o) for o in _OFFSETS))
_SIDES = {"l": "_l", "r": "_r"}
SOURCE_MAP = RetargetMap(
    frames={
        "root": "pelvis", "belly": ("pelvis", "chest", 1 / 3), "spine": ("pelvis", "chest", 2 / 3),
        "chest": "chest", "neck": "neck",
        **{s + k: k + p for s, p in _SIDES.items() for k in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")},
    },
    aims={s + k: (k + p, c + p) for s, p in _SIDES.items() for k, c in
          (("hip", "knee"), ("knee", "ankle"), ("shoulder", "elbow"), ("elbow", "wrist"))},
    angle_joints={"neck": "neck", **{s + k: k + p for s, p in _SIDES.items()
                                     for k in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")}},
)  # fmt: skip


def _motion(frames=24, seed=0):
    generator = torch.Generator().manual_seed(seed)
    vectors = (torch.rand(frames, len(_NAMES), 3, generator=generator, dtype=torch.float64) - 0.5) * 1.6
    vectors[:, 0] = torch.tensor([0.1, 0.0, 0.05], dtype=torch.float64) + vectors[:, 0] * 0.2
    vectors[:, 0, 1] += torch.linspace(0, 3.0, frames, dtype=torch.float64)  # turn about the vertical
    root = torch.zeros(frames, 3, dtype=torch.float64)
    root[:, 0] = torch.linspace(0, 2.0, frames, dtype=torch.float64)
    root[:, 1] = 1.0
    times = torch.arange(frames, dtype=torch.float64) / 30
    return SourceMotion(SOURCE, axis_angle_to_matrix(vectors), root, times)


def _source_to_smpl_z_up(points):
    # Source (x forward, y up, z right) -> SMPL Y-up (x left, y up, z forward) -> Z-up (x, -z, y).
    return torch.stack((-points[..., 2], -points[..., 0], points[..., 1]), dim=-1)


def test_limbs_point_along_the_source_bones_in_the_z_up_frame():
    motion = _motion()
    local, root = retarget(motion, SOURCE_MAP)
    assert local.shape == (24, 22, 3, 3) and root.shape == (24, 3)
    smpl = forward_kinematics(local, root, SMPL_22)
    source, _ = source_fk(motion)
    for start, end, s_start, s_end in (
        ("lknee", "lankle", "knee_l", "ankle_l"), ("rhip", "rknee", "hip_r", "knee_r"),
        ("lshoulder", "lelbow", "shoulder_l", "elbow_l"), ("relbow", "rwrist", "elbow_r", "wrist_r"),
    ):  # fmt: skip
        d_smpl = smpl[:, SMPL_22.names.index(end)] - smpl[:, SMPL_22.names.index(start)]
        d_source = _source_to_smpl_z_up(source[:, _NAMES.index(s_end)] - source[:, _NAMES.index(s_start)])
        cos = torch.nn.functional.cosine_similarity(d_smpl, d_source, dim=-1)
        assert bool((cos > 1 - 1e-9).all()), (start, end, cos.min())


def test_joint_angles_are_kept():
    motion = _motion(seed=1)
    local, root = retarget(motion, SOURCE_MAP)
    errors = angle_errors(motion, SOURCE_MAP, local, root)
    assert errors.shape == (24, 8)
    assert float(errors.max()) < 1e-6
    # The check can fail: a changed elbow shows up in the elbow columns only.
    bent = local.clone()
    bent[:, SMPL_22.names.index("lelbow")] = bent[:, SMPL_22.names.index("lelbow")] @ axis_angle_to_matrix(
        torch.tensor([0.0, 0.5, 0.0], dtype=torch.float64)
    )
    changed = angle_errors(motion, SOURCE_MAP, bent, root)
    assert float(changed[:, 2].mean()) > 5.0 and float(changed[:, [0, 1, 3]].max()) < 1e-6


def test_rest_pose_hangs_the_arms_and_scales_the_root_by_leg_length():
    rest = SourceMotion(
        SOURCE, torch.eye(3, dtype=torch.float64).repeat(1, len(_NAMES), 1, 1),
        torch.tensor([[0.5, 0.9, 0.0]], dtype=torch.float64), torch.zeros(1, dtype=torch.float64),
    )  # fmt: skip
    local, root = retarget(rest, SOURCE_MAP)
    smpl = forward_kinematics(local, root, SMPL_22)[0]
    names = SMPL_22.names
    assert smpl[names.index("lwrist"), 2] < smpl[names.index("lelbow"), 2] < smpl[names.index("lshoulder"), 2]
    assert smpl[names.index("head"), 2] > smpl[names.index("neck"), 2] > smpl[0, 2]
    assert smpl[names.index("lhip"), 0] > smpl[names.index("rhip"), 0]  # left is +x, as in SMPL
    offsets = SMPL_22.offsets_tensor(torch.float64)
    ratio = float(torch.linalg.vector_norm(offsets[[4, 5, 7, 8]], dim=-1).sum() / 2) / 0.9
    hip_centre = 0.5 * (smpl[1] + smpl[2])
    torch.testing.assert_close(hip_centre, _source_to_smpl_z_up(torch.tensor([0.5, 0.9, 0.0])).double() * ratio)


def test_a_map_naming_a_missing_joint_is_refused():
    frames = dict(SOURCE_MAP.frames, lwrist="hand_l")
    with pytest.raises(ValueError, match="no joint 'hand_l'"):
        retarget(_motion(), RetargetMap(frames, SOURCE_MAP.aims, SOURCE_MAP.angle_joints))
    with pytest.raises(ValueError, match="must map"):
        retarget(_motion(), RetargetMap({"root": "pelvis"}, {}, SOURCE_MAP.angle_joints))


def test_joint_angles_of_a_straight_and_a_bent_limb():
    points = {name: torch.zeros(1, 3) for name in ANGLE_JOINTS}
    points["neck"] = torch.tensor([[0.0, 0.0, 1.0]])
    points["lknee"], points["lankle"] = torch.tensor([[0.0, 0.0, -0.4]]), torch.tensor([[0.0, 0.4, -0.4]])
    angles = joint_angles(points)
    assert angles[0, 0] == pytest.approx(90.0) and angles[0, 4] == pytest.approx(180.0)


_MOTIONS = "data/motions"


def _pybullet_root() -> Path:
    pybullet_data = pytest.importorskip("pybullet_data")
    return Path(pybullet_data.getDataPath())


@pytest.mark.parametrize("spec", catalog.deepmimic_clips(), ids=lambda s: s.name)
def test_every_deepmimic_clip_retargets_under_the_goal(spec):
    root = _pybullet_root()
    humanoid = read_humanoid_urdf(root / "humanoid/humanoid.urdf")
    motion, _ = read_deepmimic_motion(root / spec.file.removeprefix("pybullet_data/"), humanoid)
    motion = resample_motion(motion)
    local, root_positions = retarget(motion, catalog.DEEPMIMIC_MAP)
    errors = angle_errors(motion, catalog.DEEPMIMIC_MAP, local, root_positions)
    assert float(errors.mean()) < 5.0
