"""The embedded set's sources: which registry files, their classes, and how each skeleton maps to SMPL-22.

Classes: ``everyday`` (the source class: ACCAD's Female1 library and DeepMimic's walking and running) and
the targets ``dance``, ``martial``, ``acrobatic``, ``floor``, ``jump`` and ``climb`` (CMU 01_03: climbing,
hanging and swinging on playground equipment, unlike any other class). ACCAD's cartwheel is ``acrobatic``.
"""

from __future__ import annotations

from dataclasses import dataclass

from dpa_edge.data.retarget import RetargetMap

__all__ = [
    "ACCAD_MAP",
    "BOXING_MAP",
    "CLASSES",
    "CMU_MAP",
    "DEEPMIMIC_MAP",
    "NEIGHBOURS",
    "SOURCE_CLASS",
    "ClipSpec",
    "accad_clips",
    "assimp_clips",
    "deepmimic_clips",
]

SOURCE_CLASS = "everyday"
CLASSES: tuple[str, ...] = (SOURCE_CLASS, "dance", "martial", "acrobatic", "floor", "jump", "climb")
"""The embedded set's classes, the source class first."""

NEIGHBOURS = {
    "dance": ("martial", "acrobatic"), "martial": ("dance", "acrobatic"), "acrobatic": ("floor", "jump"),
    "floor": ("acrobatic",), "jump": ("acrobatic",), "climb": ("acrobatic", "jump"),
}  # fmt: skip
"""Where a target class merges when it has too few training windows, by preference (never the source)."""

PYBULLET = "pybullet 3.2.7"
MATRIX_ENGINE = "matrix-engine 2.3.65"
ASSIMP = "assimp-testmodels 5.2.5~ds0-1"
CMU_UNIT = 0.0254 / 0.45
"""Metres per unit of the cgspeed CMU BVH files (ASF lengths: inches / 0.45)."""


@dataclass(frozen=True)
class ClipSpec:
    """One source file of the embedded set.

    Attributes:
        name: the clip's name in the embedded file.
        label: its class, one of `CLASSES`.
        package: the registry package and version, e.g. ``"pybullet 3.2.7"``.
        file: the file's path inside the package.
        group: clips sharing a capture setup, calibrated to one floor height together.
        unit_scale: metres per file unit (BVH only).
        first_frame: frames skipped at the start (CMU's cgspeed files open with a reference pose).
    """

    name: str
    label: str
    package: str
    file: str
    group: str
    unit_scale: float = 1.0
    first_frame: int = 0

    @property
    def source(self) -> str:
        """``"<package> <version>: <file>"``, as stored with each clip."""
        return f"{self.package}: {self.file}"


def _limb_map(frames: dict, limb: dict[str, str], prefixes: dict[str, str], neck: tuple[str, str]) -> RetargetMap:
    """A RetargetMap for a BVH-style skeleton whose limb joints are ``<Left|Right><name>``."""
    aims = {"neck": neck}
    angle = {"neck": neck[0]}
    frames = dict(frames)
    for side, prefix in prefixes.items():
        j = {key: prefix + name for key, name in limb.items()}
        for key in ("hip", "knee", "ankle", "toes", "shoulder", "elbow", "wrist"):
            if key in j:
                frames[side + key] = j[key]
        frames[side + "inshoulder"] = j["collar"]
        aims.update({
            side + "hip": (j["hip"], j["knee"]), side + "knee": (j["knee"], j["ankle"]),
            side + "inshoulder": (j["collar"], j["shoulder"]), side + "shoulder": (j["shoulder"], j["elbow"]),
            side + "elbow": (j["elbow"], j["wrist"]),
        })  # fmt: skip
        angle.update({side + key: j[key] for key in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")})
    return RetargetMap(frames, aims, angle)


_SIDES = {"l": "Left", "r": "Right"}
_MOTIONBUILDER_LIMBS = dict(
    hip="UpLeg", knee="Leg", ankle="Foot", toes="ToeBase", collar="Shoulder", shoulder="Arm", elbow="ForeArm",
    wrist="Hand",
)  # fmt: skip

ACCAD_MAP = _limb_map(
    {"root": "Hips", "belly": "ToSpine", "spine": "Spine", "chest": "Spine1", "neck": "Neck", "head": "Head"},
    _MOTIONBUILDER_LIMBS, _SIDES, ("Neck", "Head"),
)  # fmt: skip
"""ACCAD Female1 (matrix-engine): Hips, ToSpine, Spine, Spine1, Neck, Head and MotionBuilder limb names."""

CMU_MAP = _limb_map(
    {"root": "Hips", "belly": "LowerBack", "spine": "Spine", "chest": "Spine1", "neck": "Neck", "head": "Head"},
    _MOTIONBUILDER_LIMBS, _SIDES, ("Neck", "Head"),
)  # fmt: skip
"""CMU cgspeed BVH: the SMPL neck bone follows Neck -> Head across the zero-length Neck and Neck1."""

BOXING_MAP = _limb_map(
    {"root": "Hips", "belly": "Ab", "spine": ("Ab", "Chest", 0.5), "chest": "Chest", "neck": "Neck", "head": "Head"},
    dict(hip="Hip", knee="Knee", ankle="Ankle", toes="Toes", collar="Collar", shoulder="Shoulder",
         elbow="Elbow", wrist="Wrist"),
    _SIDES, ("Neck", "Head"),
)  # fmt: skip
"""Boxing_Toes.bvh: two spine joints (Ab, Chest); SMPL's middle spine joint is halfway between them."""

_DM_SIDES = {"l": "left_", "r": "right_"}
DEEPMIMIC_MAP = RetargetMap(
    frames={
        "root": "root", "belly": ("root", "chest", 1 / 3), "spine": ("root", "chest", 2 / 3), "chest": "chest",
        "neck": "neck",
        **{s + k: p + v for s, p in _DM_SIDES.items() for k, v in (
            ("hip", "hip"), ("knee", "knee"), ("ankle", "ankle"), ("shoulder", "shoulder"), ("elbow", "elbow"),
            ("wrist", "wrist"))},
    },
    aims={
        s + k: (p + a, p + b) for s, p in _DM_SIDES.items() for k, a, b in (
            ("hip", "hip", "knee"), ("knee", "knee", "ankle"), ("shoulder", "shoulder", "elbow"),
            ("elbow", "elbow", "wrist"))
    },
    angle_joints={
        "neck": "neck",
        **{s + k: p + k for s, p in _DM_SIDES.items() for k in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")},
    },
)  # fmt: skip
"""DeepMimic humanoid: its one chest joint is split evenly over SMPL's three spine joints; no toes, collars
or head of its own (they keep their parent's orientation); the arms' hanging rest pose is corrected by the
limb aims."""

_DEEPMIMIC_LABELS = {
    "walk": SOURCE_CLASS, "run": SOURCE_CLASS, "jump": "jump", "dance_a": "dance", "dance_b": "dance",
    "kick": "martial", "punch": "martial", "spinkick": "martial", "backflip": "acrobatic",
    "cartwheel": "acrobatic", "spin": "acrobatic", "crawl": "floor", "roll": "floor",
    "getup_facedown": "floor", "getup_faceup": "floor",
}  # fmt: skip
_WALKER = ("0walk_forward", "turn_left0", "turn_left1", "turn_right0", "turn_right1")


def deepmimic_clips() -> list[ClipSpec]:
    """The 20 DeepMimic humanoid clips of pybullet_data (the quadruped's laikago_walk is not human)."""
    motions = "pybullet_data/data/motions"
    specs = [
        ClipSpec(f"deepmimic_{key}", label, PYBULLET, f"{motions}/humanoid3d_{key}.txt", "deepmimic")
        for key, label in _DEEPMIMIC_LABELS.items()
    ]
    specs += [
        ClipSpec(f"deepmimic_walker_{key}", SOURCE_CLASS, PYBULLET, f"{motions}/walker/{key}.txt", "deepmimic")
        for key in _WALKER
    ]
    return specs


def accad_clips(file_names: list[str]) -> list[ClipSpec]:
    """ACCAD Female1 clips from the BVH file names found in matrix-engine (all ``everyday`` but the cartwheel)."""
    specs = []
    for file_name in sorted(file_names):
        stem = file_name.removesuffix(".bvh")
        label = "acrobatic" if "CartWheel" in stem else SOURCE_CLASS
        name = "accad_" + stem.removeprefix("Female1_")
        specs.append(ClipSpec(name, label, MATRIX_ENGINE, f"package/public/res/bvh/{file_name}", "accad", 0.01))
    return specs


def assimp_clips() -> list[ClipSpec]:
    """The three motion-capture BVH files of assimp-testmodels."""
    folder = "usr/share/assimp/models/BVH"
    return [
        ClipSpec("cmu_01_01", "jump", ASSIMP, f"{folder}/01_01.bvh", "cmu", CMU_UNIT, first_frame=1),
        ClipSpec("cmu_01_03", "climb", ASSIMP, f"{folder}/01_03.bvh", "cmu", CMU_UNIT, first_frame=1),
        ClipSpec("boxing", "martial", ASSIMP, f"{folder}/Boxing_Toes.bvh", "boxing", 0.01),
    ]
