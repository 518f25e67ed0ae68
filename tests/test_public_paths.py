"""The module paths users and independent checks import keep working, whichever wing holds the code."""

import importlib
import subprocess
import sys

import pytest

PATHS = {
    "dpa_edge": ["MotionTransitionPipeline", "MotionTransitionOutput", "load_edge_checkpoint", "DanceDecoder",
                 "edge_scheduler", "edge_preset"],
    "dpa_edge.skeleton": ["forward_kinematics", "SMPL_22", "SMPL_24"],
    "dpa_edge.data": ["embedded_clips"],
    "dpa_edge.train": ["PRESETS", "TrainConfig", "main"],
    "dpa_edge.rotations": ["axis_angle_to_matrix", "matrix_to_rotation_6d"],
    "dpa_edge.metrics": ["fid", "diversity", "kinetic_features", "manual_features"],
    "dpa_edge.protocol": ["jerk_curve", "jerk_level", "peak_jerk", "area_under_jerk", "seam_frames", "JERK_WINDOW"],
    "dpa_edge.evaluate": ["main", "compare", "CompareConfig"],
    "dpa_edge.model": ["DanceDecoder"],
    "dpa_edge.cli": ["main", "generate_transition", "load_motion_model", "METHODS", "UsageError"],
    "dpa_guidance": ["ControlEnergyGuidance", "ScheduleGuidance", "LongRangeSampler", "SampleResult",
                     "linear_schedule", "sigmoid_schedule", "sine_schedule", "cosine_schedule"],
    "dpa_guidance.energy": ["MixingProblem"],
    "dpa_guidance.solvers": ["solve_exact", "solve_adam"],
    "dpa_guidance.pace": ["Calibration", "CalibratedSchedule", "PROFILES", "parse_profile", "RAMP_HALF_WIDTH"],
}


@pytest.mark.parametrize("module", sorted(PATHS))
def test_the_names_import_from_their_paths(module):
    loaded = importlib.import_module(module)
    assert [name for name in PATHS[module] if not hasattr(loaded, name)] == []


def test_the_re_exported_objects_are_the_wings_own():
    from dpa_edge import metrics, protocol, skeleton, train
    from dpa_edge.evaluation import metrics as wing_metrics
    from dpa_edge.evaluation import protocol as wing_protocol
    from dpa_edge.model import recipe
    from dpa_edge.model import skeleton as wing_skeleton

    assert metrics.fid is wing_metrics.fid and protocol.peak_jerk is wing_protocol.peak_jerk
    assert skeleton.forward_kinematics is wing_skeleton.forward_kinematics and train.PRESETS is recipe.PRESETS


@pytest.mark.parametrize("module", ["dpa_edge.evaluate", "dpa_edge.train"])
def test_python_dash_m_runs_the_old_entry_points(module):
    done = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and "usage: dpa-motion" in done.stdout, done.stderr[-2000:]
