"""dpa-guidance: control-energy guidance for long-range diffusion sampling across domains (M-DPA)."""

from importlib.metadata import PackageNotFoundError, version

from .energy import MixingProblem
from .guidance import ControlEnergyGuidance, ScheduleGuidance, TransitionGuidance
from .known import KnownFrames
from .pace import CalibratedGuidance, CalibratedSchedule, Calibration, calibrated_schedule, progress_profile
from .sampling import LongRangeSampler, SampleResult, StreamedSegment, assemble_segments, slice_windows
from .scheduler_step import NonFiniteStep, guarded_step
from .schedules import cosine_schedule, linear_schedule, sigmoid_schedule, sine_schedule, step_schedule
from .solvers import solve_adam, solve_exact
from .timeline import SegmentConditions, segment_conditions

try:
    __version__ = version("dpa-guidance")
except PackageNotFoundError:  # pragma: no cover - source tree without install
    __version__ = "0.0.0"

__all__ = [
    "CalibratedGuidance",
    "CalibratedSchedule",
    "Calibration",
    "ControlEnergyGuidance",
    "KnownFrames",
    "LongRangeSampler",
    "MixingProblem",
    "NonFiniteStep",
    "SampleResult",
    "SegmentConditions",
    "ScheduleGuidance",
    "StreamedSegment",
    "TransitionGuidance",
    "assemble_segments",
    "calibrated_schedule",
    "cosine_schedule",
    "guarded_step",
    "linear_schedule",
    "progress_profile",
    "segment_conditions",
    "sigmoid_schedule",
    "sine_schedule",
    "slice_windows",
    "solve_adam",
    "solve_exact",
    "step_schedule",
    "__version__",
]
