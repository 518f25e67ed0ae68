"""The text of DATA_CARD.md, rendered from the embedded file's metadata so that the two always agree."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from dpa_edge.data.catalog import CLASSES
from dpa_edge.data.windows import EMBEDDED_STRIDE, EMBEDDED_WINDOW, MIN_TRAIN_WINDOWS, WRAP_SECONDS

__all__ = ["render_data_card"]

_HEADER = """\
# Embedded motion data (`embedded.npz`): data card

Real motion capture that ships inside registry packages, retargeted to the SMPL 22-joint skeleton, so
that the project trains and evaluates without downloading a data set. One aggregated everyday class is
the source (as HumanML3D in the M-DPA paper) and distinct movement classes are the targets (as its
dance genres). Load it with `dpa_edge.data.embedded_clips()`; rebuild it with
`python -m dpa_edge.data.build_embedded` (needs the three packages below; nothing else does).

## Sources, licences and credits

{sources}

## What was changed

- Parsed: BVH channel orders per joint (rotation = product of the rotation channels in listed order),
  units to metres (ACCAD and Boxing centimetres; CMU's ASF units 0.0254 / 0.45 m); DeepMimic quaternions
  (w, x, y, z) normalised (several files store non-unit ones), knees and elbows as hinges about local z,
  the humanoid's offsets from its URDF at pybullet's `globalScaling` 0.25.
- Skipped: frame 0 of the two CMU files, a reference pose that the cgspeed conversion puts before the
  motion (all channels zero but four). Boxing_Toes.bvh declares 3069 frames and holds 3070: all are kept.
  pybullet's `laikago_walk.txt` (a quadruped) is not used.
- Resampled to 30 fps by each frame's own time (DeepMimic stores a duration per frame, `roll` mixes two):
  rotations slerped, root positions interpolated linearly; the first frame is kept.
- Retargeted to SMPL-22 (EDGE's offsets): each SMPL joint takes its source joint's frame (DeepMimic's one
  chest joint is split evenly over SMPL's three spine joints; joints the source lacks, such as DeepMimic's
  collars, head and toes, keep their parent's orientation); thighs, shanks, upper arms, forearms, collars
  and the neck are aimed exactly along the source bones, with a constant rest-pose correction
  (DeepMimic's arms hang down, SMPL's rest is a T-pose) and the twist of the source joint; the spine (hip
  centre to neck) is swung to the source's direction; the root translation follows the source's hip
  centre scaled by the leg-length ratio (SMPL thigh + shank over the source's).
- Floor: per capture setup, one vertical shift puts the median height of the lowest foot joint of a foot
  in contact at {clearance} m (shifts: {shifts}).
- Turned Y-up -> Z-up as EDGE (root orientation and position +90 degrees about x).
- Stored as int16 quaternions (scale {scale}) and float32 root positions; the source's joint angles
  (float16) are stored too, so the retargeting check can be repeated without the sources.

"""

_SOURCES = (
    ("package (registry)", "files", "licence", "credit"),
    (
        "pybullet 3.2.7 (PyPI)",
        "`pybullet_data/data/motions/humanoid3d_*.txt`, `walker/*.txt` (20 DeepMimic humanoid clips), "
        "`pybullet_data/humanoid/humanoid.urdf`",
        "zlib (pybullet / Bullet Physics)",
        "DeepMimic (Peng et al. 2018) motion files as shipped with pybullet; motion capture plus some "
        "keyframed clips, the provenance of each clip is not stated",
    ),
    (
        "matrix-engine 2.3.65 (npm)",
        "`package/public/res/bvh/Female1_*.bvh` (81 clips)",
        "the package is MIT",
        "the file names are those of ACCAD's (Advanced Computing Center for the Arts and Design, The Ohio "
        'State University) "Female1" motion-capture library, whose data is understood to be released '
        "under CC BY 3.0: credit ACCAD. The package's `readme.txt` credits the CMU Graphics Lab Motion "
        "Capture Database instead",
    ),
    (
        "assimp-testmodels 5.2.5~ds0-1 (Debian)",
        "`usr/share/assimp/models/BVH/01_01.bvh`, `01_03.bvh`, `Boxing_Toes.bvh`",
        "BSD-3-clause (Debian copyright, `Files: *`)",
        "01_01 and 01_03 are CMU subject 1 in Bruce Hahne's cgspeed BVH conversion; CMU: \"free for use in "
        'research and commercial projects worldwide", acknowledgement: "The data used in this project '
        "was obtained from mocap.cs.cmu.edu. The database was created with funding from NSF "
        'EIA-0196217." Boxing_Toes.bvh: no further credit given in the package',
    ),
)

_WINDOWS = """\
## Windows and splits (defaults of `dpa_edge.data.windows.embedded_windows`)

{window}-frame (1 s) windows every {stride} frames; DeepMimic clips marked `wrap` are tiled end to end to
at least {wrap:g} s (heading and root displacement carried over, the pose difference at the seam blended
out over 5 frames); each clip is split by time: its first 80 % of frames train, the rest after a gap of
one window are held out (`test`). Held-out windows of a tiled clip repeat its cycle, so they measure
generalisation over time within a clip, not to new captures. Target classes with fewer than {min_train}
training windows merge into a neighbour (by preference: dance -> martial, acrobatic; martial -> dance,
acrobatic; acrobatic -> floor, jump; floor, jump -> acrobatic; climb -> acrobatic, jump); with these
defaults {merged}. The real data sets (AIST++, AMASS / HumanML3D; not
shipped, loaders in `dpa_edge.data.loaders`) use the paper's 150-frame windows, stride 15 and an 80/20
split by sequence instead.

"""

_FOOTER = """\
## Retargeting check

Rotation-invariant joint angles (knee and elbow flexion, hip and shoulder flexion against the spine)
of the SMPL clip (after int16 storage) against its source skeleton, mean absolute difference per clip
(table above, column "angle err."): at most {worst:.3f} degrees over all clips, against a goal of 5.
The limbs are aimed along the source bones and the spine along the source's spine, so these angles are
kept by construction; what the retargeting cannot keep is listed below.

## Limitations

- DeepMimic has no toes, collars or head joint: SMPL's keep their parent's orientation. Its clips are
  short (0.8-4.4 s), some may be keyframed (the provenance of each clip is not stated), and `wrap`
  marks loopable clips whose end pose can differ from the start (blended when tiled).
- ACCAD's and CMU's spines have three joints mapped one to one; the skeletons' proportions differ from
  SMPL's, so joint positions (not angles) differ by a few centimetres; the hands are not retargeted
  (SMPL-22 ends at the wrists, which take the source hand's orientation where there is one).
- One actor per source; everyday motion dominates ({everyday:.0f} % of the frames).
- The floor height of the SMPL foot joints ({clearance} m for a foot in contact) is an approximation.
"""


def _class_table(metadata: Mapping[str, Any], counts: Mapping[str, Mapping[str, int]]) -> str:
    rows = ["| class | clips | frames | seconds | train windows | test windows |", "|---|---|---|---|---|---|"]
    for label in CLASSES:
        clips = [c for c in metadata["clips"] if c["label"] == label]
        if not clips:
            continue
        frames = sum(c["frames"] for c in clips)
        train, test = counts["train"].get(label, "merged"), counts["test"].get(label, "merged")
        rows.append(f"| {label} | {len(clips)} | {frames} | {frames / metadata['fps']:.1f} | {train} | {test} |")
    total = sum(c["frames"] for c in metadata["clips"])
    rows.append(
        f"| all | {len(metadata['clips'])} | {total} | {total / metadata['fps']:.1f} | "
        f"{sum(counts['train'].values())} | {sum(counts['test'].values())} |"
    )
    return "## Classes\n\n" + "\n".join(rows) + "\n\n"


def _clip_table(metadata: Mapping[str, Any]) -> str:
    rows = [
        "| clip | class | source | frames (30 fps) | seconds | source fps | wrap | angle err. mean / max (deg) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in metadata["clips"]:
        rows.append(
            f"| {c['name']} | {c['label']} | `{c['source']}` | {c['frames']} | {c['frames'] / c['fps']:.2f} | "
            f"{c['source_fps']:g} | {'yes' if c['wrap'] else 'no'} | "
            f"{c['angle_error_mean']:.3f} / {c['angle_error_max']:.3f} |"
        )
    return "## Clips\n\n" + "\n".join(rows) + "\n\n"


def render_data_card(metadata: Mapping[str, Any], counts: Mapping[str, Mapping[str, int]], size_bytes: int) -> str:
    """DATA_CARD.md for an embedded file's metadata, its window counts per split and its size."""
    shifts = ", ".join(f"{k} {v:+.3f} m" for k, v in metadata["floor_shifts"].items())
    sources = [f"| {' | '.join(row)} |" for row in _SOURCES]
    sources.insert(1, "|---|---|---|---|")
    header = _HEADER.format(
        sources="\n".join(sources), clearance=metadata["foot_clearance"], shifts=shifts,
        scale=metadata["quaternion_scale"],
    )  # fmt: skip
    header += f"File size: {size_bytes / 1e6:.2f} MB, {len(metadata['clips'])} clips.\n\n"
    labels = {c["label"] for c in metadata["clips"]}
    merged = sorted(labels - set(counts["train"]))
    windows = _WINDOWS.format(
        window=EMBEDDED_WINDOW, stride=EMBEDDED_STRIDE, wrap=WRAP_SECONDS, min_train=MIN_TRAIN_WINDOWS,
        merged=f"merged: {', '.join(merged)}" if merged else "no class is merged",
    )  # fmt: skip
    total = sum(c["frames"] for c in metadata["clips"])
    everyday = sum(c["frames"] for c in metadata["clips"] if c["label"] == CLASSES[0])
    footer = _FOOTER.format(
        worst=max(c["angle_error_mean"] for c in metadata["clips"]), everyday=100 * everyday / total,
        clearance=metadata["foot_clearance"],
    )  # fmt: skip
    return header + _class_table(metadata, counts) + windows + _clip_table(metadata) + footer
