"""Saving a sampled transition: its motion files (`dpa_edge.io.export`) or a video of it (`dpa_edge.io.render`)."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from dpa_edge.generation.methods import METHOD_TITLES
from dpa_edge.io.export import (
    GLTF_EXTENSIONS,
    MOTION_EXTENSIONS,
    check_extension,
    mp4_available,
    write_motion,
    write_video,
)
from dpa_edge.transition import Transition

if TYPE_CHECKING:  # matplotlib is imported only when something is rendered
    from dpa_edge.io.render import Panel

__all__ = ["transition_panel", "write_transition", "write_video_of"]


def transition_panel(transition: Transition) -> Panel:
    """The render panel of a transition."""
    from dpa_edge.io.render import Panel

    return Panel(METHOD_TITLES.get(transition.method, transition.method), transition.motion.joints.numpy(),
                 transition.frame_weights(), transition.frame_segments(), transition.num_segments)  # fmt: skip


def write_video_of(path: str | Path, transitions: Sequence[Transition], progress: bool = True) -> Path:
    """Render the transitions side by side into a video; ``.mp4`` falls back to ``.gif`` (said on stderr)."""
    from dpa_edge.io.render import render_frames

    path = Path(path)
    if path.suffix.lower() == ".mp4" and not mp4_available():
        path = path.with_suffix(".gif")
        print(f"MP4 needs imageio-ffmpeg (pip install imageio-ffmpeg): writing a GIF instead, {path}", file=sys.stderr)
    panels = [transition_panel(t) for t in transitions]
    frames, fps = render_frames(panels, fps=transitions[0].motion.fps, progress=progress)
    return write_video(path, frames, fps)


def write_transition(path: str | Path, transition: Transition, progress: bool = True) -> Path:
    """Save a transition in the format of the path's extension (`SUPPORTED_EXTENSIONS`)."""
    if check_extension(path) in MOTION_EXTENSIONS + GLTF_EXTENSIONS:
        return write_motion(path, transition.motion, transition.records())
    return write_video_of(path, [transition], progress)
