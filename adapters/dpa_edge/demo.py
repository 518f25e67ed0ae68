"""``dpa-motion demo``: everyday -> dance with M-DPA and with Sine, the same seed, sampler and stitching."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dpa_edge.evaluation.protocol import acceleration_profile, seam_frames, velocity_jumps
from dpa_edge.generation.methods import METHOD_TITLES
from dpa_edge.io.export import MOTION_EXTENSIONS
from dpa_edge.io.save import transition_panel, write_transition, write_video_of
from dpa_edge.transition import DEFAULT_SEGMENTS, DEFAULT_STEPS, Transition, generate_transition, load_motion_model

__all__ = ["DEMO_METHODS", "run_demo", "summary_table"]

DEMO_SOURCE, DEMO_TARGET = "everyday", "dance"
DEMO_METHODS = ("mdpa", "sine")
DEMO_SETTINGS = {False: (DEFAULT_SEGMENTS, DEFAULT_STEPS), True: (3, 10)}
"""(segments, steps) of the full demo and of ``--quick``."""


def _demo_classes(classes: Sequence[str]) -> tuple[str, str]:
    """The demo's source and target: everyday -> dance, or the model's first and last class without them."""
    source = DEMO_SOURCE if DEMO_SOURCE in classes else classes[0]
    target = DEMO_TARGET if DEMO_TARGET in classes else next(c for c in reversed(classes) if c != source)
    return source, target


def _seam_jump(transition: Transition) -> float:
    """Mean joint-velocity jump (m/s^2) at the segment seams (`dpa_edge.evaluation.protocol`)."""
    jumps = velocity_jumps(transition.motion.joints.numpy(), transition.motion.fps)
    seams = seam_frames(transition.num_segments, transition.segment_length, transition.overlap)
    return float(np.mean([jumps[b - 2] for b in seams if 2 <= b < len(jumps) + 2]))


def summary_table(transitions: dict[str, Transition]) -> str:
    """The demo's table: final control energy, final overlap cost, objective summed over steps, seam jump, time."""
    header = ["method", "energy (last step)", "overlap cost (last step)", "objective (sum)", "seam jump m/s^2",
              "sampling s"]  # fmt: skip
    rows = []
    for transition in transitions.values():
        result = transition.result
        seam = _seam_jump(transition)
        rows.append([METHOD_TITLES[transition.method], f"{float(result.energy[-1, 0]):.4g}",
                     f"{float(result.overlap_cost[-1, 0]):.4g}", f"{float(result.objective[:, 0].sum()):.4g}",
                     f"{seam:.3g}", f"{transition.wall_time:.1f}"])  # fmt: skip
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]
    lines = ["  ".join(cell.rjust(w) if i else cell.ljust(w) for i, (cell, w) in enumerate(zip(row, widths)))
             for row in [header, *rows]]  # fmt: skip
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def run_demo(out: Path, quick: bool = False, model: str | Path | None = None, seed: int = 0,
             quiet: bool = False) -> dict[str, Path]:  # fmt: skip
    """Everyday -> dance with M-DPA and with Sine (same seed, sampler and stitching): files, plots, table.

    Writes into `out`: the side-by-side video (MP4, or GIF without imageio-ffmpeg), the frame strip, the
    weight-trajectory, control-energy and seam (joint acceleration along the sequence) plots, a page that plays
    both in a browser (``view.html``), and ``.npz`` / ``.bvh`` / ``.pkl`` motions per method.

    Returns:
        What was written, by short name.
    """
    from dpa_edge.evaluation.report import plot_seam_profile
    from dpa_edge.io.render import plot_energy, plot_weights, save_frame_strip
    from dpa_edge.io.viewer import write_viewer

    start = time.perf_counter()
    motion_model = load_motion_model(model)
    source, target = _demo_classes(motion_model.classes)
    segments, steps = DEMO_SETTINGS[quick]
    say = (lambda *a: None) if quiet else print
    say(f"demo: {source} -> {target}, {segments} segments, {steps} steps, seed {seed}, model {motion_model.directory}")
    transitions = {}
    for method in DEMO_METHODS:
        say(f"{METHOD_TITLES[method]}:")
        transitions[method] = generate_transition(motion_model, source, target, method, segments, steps, seed,
                                                  progress=not quiet)  # fmt: skip
    files: dict[str, Path] = {}
    for method, transition in transitions.items():
        for extension in MOTION_EXTENSIONS:
            name = f"{source}_to_{target}_{method}{extension}"
            files[name] = write_transition(out / name, transition)
    titles = {METHOD_TITLES[m]: t for m, t in transitions.items()}
    files["video"] = write_video_of(out / "transition.mp4", list(transitions.values()), progress=not quiet)
    panels = [transition_panel(t) for t in transitions.values()]
    files["frame strip"] = save_frame_strip(out / "frame_strip.png", panels)
    files["weights plot"] = plot_weights(out / "weights.png", {n: t.result.weights[:, 0] for n, t in titles.items()})
    files["energy plot"] = plot_energy(out / "energy.png", {n: t.result.energy[:, 0] for n, t in titles.items()})
    first = next(iter(transitions.values()))
    seams = seam_frames(first.num_segments, first.segment_length, first.overlap)
    profiles = {n: acceleration_profile(t.motion.joints.numpy()[None], first.motion.fps) for n, t in titles.items()}
    files["seam plot"] = plot_seam_profile(profiles, seams, first.motion.fps, out / "seams.png")
    files["viewer"] = write_viewer([files[f"{source}_to_{target}_{m}.npz"] for m in transitions], out / "view.html",
                                   titles=list(titles))
    print(summary_table(transitions))
    print(f"\nfiles in {out.resolve()}:")
    print("\n".join(f"  {path.name}" for path in files.values()))
    print(f"open {files['viewer'].resolve()} in a browser to play both")
    say(f"demo finished in {time.perf_counter() - start:.0f} s")
    return files
