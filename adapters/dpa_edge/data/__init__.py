"""Motion data: the embedded real-mocap default and loaders for AIST++ / AMASS / HumanML3D.

`embedded_clips()` returns the shipped clips (SMPL-22, 30 fps, Z-up; DATA_CARD.md says from what);
`embedded_windows()` cuts them under the embedded set's rules and `dataset_windows()` cuts real data
sets under the paper's. `load_split_windows(DataSpec(...))` reads a whole data set (the embedded one or your
AIST++ / AMASS / HumanML3D copies) into training and held-out windows with a summary; `load_model_windows()`
does it for the data a trained model recorded. Parsers, resampling and retargeting are used by
``build_embedded``.
"""

from dpa_edge.data.embedded import EMBEDDED_PATH, embedded_clips, embedded_metadata
from dpa_edge.data.loaders import (
    AIST_GENRES,
    load_aist,
    load_aist_motion,
    load_amass,
    load_amass_motion,
    load_humanml3d,
    read_humanml3d_index,
    safe_load_pickle,
)
from dpa_edge.data.motion import FPS, MotionClip, SourceMotion
from dpa_edge.data.resample import resample, resample_motion
from dpa_edge.data.retarget import RetargetMap, joint_angles, retarget
from dpa_edge.data.sources import (
    DataSpec,
    DataSummary,
    SplitWindows,
    load_model_windows,
    load_split_windows,
    model_data_spec,
)
from dpa_edge.data.windows import (
    WindowSet,
    cut_windows,
    dataset_windows,
    embedded_window_counts,
    embedded_windows,
    feature_windows,
    mirror_windows,
    print_window_counts,
    rotate_heading,
    sequence_split,
)

__all__ = [
    "AIST_GENRES",
    "EMBEDDED_PATH",
    "FPS",
    "DataSpec",
    "DataSummary",
    "MotionClip",
    "RetargetMap",
    "SourceMotion",
    "SplitWindows",
    "WindowSet",
    "cut_windows",
    "dataset_windows",
    "embedded_clips",
    "embedded_metadata",
    "embedded_window_counts",
    "embedded_windows",
    "feature_windows",
    "joint_angles",
    "load_aist",
    "load_aist_motion",
    "load_amass",
    "load_amass_motion",
    "load_humanml3d",
    "load_model_windows",
    "load_split_windows",
    "mirror_windows",
    "model_data_spec",
    "print_window_counts",
    "read_humanml3d_index",
    "resample",
    "resample_motion",
    "retarget",
    "rotate_heading",
    "safe_load_pickle",
    "sequence_split",
]
