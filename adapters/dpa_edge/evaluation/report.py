"""The comparison's outputs: the markdown table, strict JSON and the paper's figures (Figs. 4 and 5).

Pure functions of what `dpa_edge.evaluation.compare.compare` returns; nothing here generates or scores.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dpa_edge.generation.methods import EXTRA_ROWS, LABELS, MDPA_METHODS

__all__ = ["EXTRA_ROWS", "LABELS", "format_paced_table", "format_table", "plot_figures", "plot_pace_frontier",
           "plot_seam_profile", "plot_seams", "write_json"]

_COLUMNS = (("fid_k", "FID_k"), ("fid_m", "FID_m"), ("div_k", "Div_k"), ("div_m", "Div_m"),
            ("accel_mean", "acc"), ("accel_var", "acc var"), ("jerk_mean", "jerk"), ("jerk_var", "jerk var"),
            ("source_prob_start", "P_src(0)"), ("target_prob_end", "P_tgt(T)"), ("rise_frames", "rise"),
            ("rise_ratio", "rise/lin"), ("max_drop", "drop"), ("seam_percentile", "seam pct"),
            ("seam_ratio", "seam/int"), ("pj", "PJ"), ("auj", "AUJ"), ("seam_accel_ratio", "seam/int acc"),
            ("energy_total", "energy"), ("fid_k_matched", "FID_k sm"),
            ("fid_m_matched", "FID_m sm"))
_FINE_COLUMNS = (("target_prob_end", "P_tgt(T) fine"), ("rise_frames", "rise fine"), ("rise_ratio", "rise/lin fine"),
                 ("max_drop", "drop fine"), ("gradual", "gradual fine"))
"""The fine instrument's columns (``fine`` in each row), shown when some row has them."""


def _cell(value) -> str:
    """One table cell."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float) and math.isnan(value):
        return "n/a"
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def format_table(results: dict) -> str:
    """A markdown table of the comparison, then the sample counts of every FID."""
    rows = {"ground_truth": results["ground_truth"], **results["methods"]}
    fine = _FINE_COLUMNS if any("fine" in scores for scores in rows.values()) else ()
    header = ["method", *(name for _, name in _COLUMNS), "gradual", *(name for _, name in fine)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for method, scores in rows.items():
        cells = [_cell(scores.get(key)) for key, _ in _COLUMNS] + [_cell(scores.get("gradual"))]
        cells += [_cell(scores.get("fine", {}).get(key)) for key, _ in fine]
        lines.append("| " + " | ".join([_title(method, scores), *cells]) + " |")
    lines.append("")
    for method, scores in rows.items():
        lines.append(f"{_title(method, scores)}: FID_k {_cell(scores['fid_k'])}, FID_m {_cell(scores['fid_m'])} "
                     f"({scores['num_generated']} clips against {scores['num_gt']} GT clips)")
    problems = sorted({p for scores in rows.values() for p in scores.get("fid_problems", ())})
    lines += [f"n/a: {problem}; compare more sequences" for problem in problems]
    return "\n".join(lines + _extra_lines(results["methods"]))


def _title(method: str, scores: dict) -> str:
    """A row's title: its own (the timeline's classes), else the method's label."""
    return scores.get("title", LABELS[method])


def _extra_lines(methods: dict) -> list[str]:
    """The optional rows' notes under the table: their GT, waypoint recognition, the continuation seam."""
    lines = []
    for method, scores in methods.items():
        if method not in EXTRA_ROWS:
            continue
        title = _title(method, scores)
        lines.append(f"{title}: GT = {scores['gt']}")
        for point in scores.get("waypoints", []):
            lines.append(f"{title}: waypoint {point['class']} at segment {point['segment']}: P({point['class']}) "
                         f"{point['probability']:.3f}, argmax {point['argmax_fraction']:.0%}; on its own frames "
                         f"{point['probability_own']:.3f}, {point['argmax_fraction_own']:.0%}")
        if "known_frames" in scores:
            lines.append(f"{title}: {scores['known_frames']} known frames (a held-out clip); boundary jump "
                         f"{scores['boundary_seam_jump']:.4g} m/s^2, data percentile "
                         f"{scores['boundary_seam_percentile']:.3g} "
                         f"(median {scores['boundary_seam_percentile_median']:.3g}; pose only "
                         f"{scores['boundary_pose_seam_percentile']:.3g}); known frames vs clip: max error "
                         f"{scores['known_max_error']:.3g} m ({scores['known_max_error_features']:.3g} normalised)")
    return lines


_PACED_COLUMNS = (("crossing", "crossing"), ("crossing_error", "vs pace"), ("rise", "rise"),
                  ("fid_k", "FID_k sm"), ("fid_m", "FID_m sm"), ("fid_k_balanced", "FID_k bal"),
                  ("fid_m_balanced", "FID_m bal"), ("pj", "PJ"), ("auj", "AUJ"), ("seam_percentile", "seam pct"),
                  ("foot_sliding", "foot slide"), ("accel_mean", "acc"), ("jerk_mean", "jerk"))
"""The scorecard's columns (`dpa_edge.evaluation.scorecard`)."""


def format_paced_table(results: dict) -> str:
    """The scorecard (`scorecard.run_paced`): a markdown table per pace, the knob chosen in each row.

    Under each table: the Ground Truth's own values of the same measures, and what the knobs are.
    """
    paced, described = results["paced"], results.get("paced_config", {})
    header = ["method", "knob", *(name for _, name in _PACED_COLUMNS)]
    lines = []
    for pace, rows in paced.items():
        target = described.get("paces", {}).get(pace)
        lines += [f"### {pace}" + ("" if target is None else f" (crossing at {target:.3g})"), "",
                  "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for method, entry in rows.items():
            knob = entry.get("knob", {})
            shown = _cell(knob.get("value")) + (" (edge)" if knob.get("at_grid_edge") else "")
            cells = [_cell(entry.get(key)) for key, _ in _PACED_COLUMNS]
            lines.append("| " + " | ".join([LABELS.get(method, method), shown, *cells]) + " |")
        lines.append("")
    gt = described.get("ground_truth", {})
    if gt:
        lines.append("Ground Truth (its own windows): " + ", ".join(
            f"{name} {_cell(gt[key])}" for key, name in (("fid_k", "FID_k"), ("fid_m", "FID_m"), ("pj", "PJ"),
                                                         ("auj", "AUJ"), ("foot_sliding", "foot slide"),
                                                         ("accel_mean", "acc"), ("jerk_mean", "jerk")) if key in gt))
    for method, knob in described.get("knobs", {}).items():
        lines.append(f"knob of {LABELS.get(method, method)}: {knob}")
    return "\n".join(lines)


def plot_pace_frontier(results: dict, directory: str | Path) -> Path:
    """Realism against pace: share-matched FID_k (and FID_m) against the measured crossing, a line per family.

    Args:
        results: what `compare` returned with its scorecard (``paced``).
        directory: the folder of the figure, ``pace_frontier.png``.

    Returns:
        The written file.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paced = results["paced"]
    path = Path(directory) / "pace_frontier.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    methods = list(dict.fromkeys(m for rows in paced.values() for m in rows))
    figure, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for axis, key, name in ((axes[0], "fid_k", "FID_k"), (axes[1], "fid_m", "FID_m")):
        for method in methods:
            points = sorted((rows[method]["crossing"], rows[method][key]) for rows in paced.values()
                            if method in rows and _finite(rows[method]["crossing"]) and _finite(rows[method][key]))
            if points:
                x, y = zip(*points)
                axis.plot(x, y, marker="o", label=LABELS.get(method, method),
                          linewidth=2.0 if method in MDPA_METHODS else 1.2)
        for pace, target in results.get("paced_config", {}).get("paces", {}).items():
            axis.axvline(target, color="grey", linestyle=":", linewidth=0.8)
            axis.annotate(pace, (target, 1.0), xycoords=("data", "axes fraction"), fontsize=7, ha="center",
                          va="bottom", color="grey")
        axis.set(xlabel="pace: where P(target) crosses 1/2\n(0 = source segment, 1 = target segment)",
                 ylabel=f"{name}, share-matched (lower: more real)")
    if axes[0].get_legend_handles_labels()[0]:  # no line where no family reached a finite crossing
        axes[0].legend(fontsize=7)
    figure.suptitle("realism against pace", y=1.04)
    figure.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(figure)
    return path


def _finite(value) -> bool:
    """Whether `value` is a finite number."""
    return isinstance(value, (int, float, np.floating)) and math.isfinite(float(value))


def _json_ready(value):
    """`value` with numpy scalars as Python numbers, tuples as lists and NaN as None."""
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return None if not math.isfinite(float(value)) else float(value)
    if isinstance(value, (np.integer, np.bool_)):
        return value.item()
    return value


def write_json(results: dict, path: str | Path) -> Path:
    """Write `results` as strict JSON (NaN as null) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_json_ready(results), indent=1, allow_nan=False) + "\n")
    return path


def plot_figures(results: dict, directory: str | Path) -> list[Path]:
    """Paper Fig. 4 (M-DPA's weights per step and segment), Fig. 5 (energy per step) and the probability curves.

    Args:
        results: what `compare` returned.
        directory: where the PNG files go.

    Returns:
        The written files.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    methods = results["methods"]
    written = []
    for name, draw in (("weights", _plot_weights), ("energy", _plot_energy), ("target_probability", _plot_curves)):
        figure = draw(plt, methods)
        if figure is not None:
            written.append(directory / f"{name}.png")
            figure.savefig(written[-1], dpi=120, bbox_inches="tight")
            plt.close(figure)
    return written


def _plot_weights(plt, methods: dict):
    """Mean optimised weight of every segment over the denoising steps (paper Fig. 4)."""
    solvers = [m for m in MDPA_METHODS if m in methods]
    if not solvers:
        return None
    figure, axes = plt.subplots(1, len(solvers), figsize=(5 * len(solvers), 3.5), squeeze=False)
    for axis, method in zip(axes[0], solvers):
        weights = np.asarray(methods[method]["weights_per_step"])
        for k in range(weights.shape[1]):
            axis.plot(weights[:, k], label=f"segment {k + 1}")
        axis.set(title=LABELS[method], xlabel="denoising step", ylabel="mixing weight w_k", ylim=(-0.05, 1.05))
        axis.legend(fontsize=7)
    return figure


def _plot_energy(plt, methods: dict):
    """Raw control energy per denoising step, Sine against M-DPA (paper Fig. 5)."""
    shown = [m for m in ("sine", *MDPA_METHODS) if m in methods]
    if not shown:
        return None
    figure, axis = plt.subplots(figsize=(5, 3.5))
    for method in shown:
        axis.plot(methods[method]["energy_per_step"], label=LABELS[method])
    axis.set(xlabel="denoising step", ylabel="control energy sum_k mean(u_k^2)", yscale="log")
    axis.legend()
    return figure


def _plot_curves(plt, methods: dict):
    """The classifier's mean target probability along the sequence, per method."""
    figure, axis = plt.subplots(figsize=(5, 3.5))
    for method, scores in methods.items():
        axis.plot(scores["curve_centres"], scores["curve"], label=_title(method, scores))
    axis.set(xlabel="frame (window centre)", ylabel="P(target class)", ylim=(-0.02, 1.02))
    axis.legend(fontsize=8)
    return figure


def plot_seam_profile(profiles: dict[str, np.ndarray], seams: Sequence[int], fps: float, path: str | Path,
                      reference: float | None = None, reference_label: str = "Ground Truth mean") -> Path:
    """Mean joint acceleration along the sequence, one line per method, the seams dotted; saved as a PNG.

    Args:
        profiles: ``{label: (T-2,) profile}``, m/s^2 (`dpa_edge.evaluation.protocol.acceleration_profile`: entry t-1 is
            frame t); lines of different lengths are drawn over their own frames.
        seams: the seam frames b (`dpa_edge.evaluation.protocol.seam_frames`), drawn between frames b-1 and b.
        fps: the frame rate (the time axis is frame / fps).
        path: the PNG file to write (its folder is created).
        reference: a level to draw as a horizontal dashed line (e.g. the real clips' mean), or None.
        reference_label: its legend entry.

    Returns:
        The written path.
    """
    if not profiles:
        raise ValueError("`profiles` is empty: give at least one method's acceleration profile")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure, axis = plt.subplots(figsize=(7, 3.5))
    for label, profile in profiles.items():
        profile = np.asarray(profile, dtype=np.float64).reshape(-1)
        axis.plot(np.arange(1, len(profile) + 1) / fps, profile, label=label, linewidth=1.2)
    for index, b in enumerate(seams):
        axis.axvline((b - 0.5) / fps, color="grey", linestyle=":", linewidth=1.0, label="seam" if index == 0 else None)
    if reference is not None and math.isfinite(reference):
        axis.axhline(reference, color="black", linestyle="--", linewidth=0.8, label=reference_label)
    axis.set(xlabel="time (s)", ylabel="mean joint acceleration (m/s^2)",
             title="root-relative joint acceleration along the sequence")
    axis.legend(fontsize=7)
    figure.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(figure)
    return path


def plot_seams(results: dict, directory: str | Path) -> Path:
    """`plot_seam_profile` of `compare`'s results: every method row's ``accel_profile``, written to ``seams.png``.

    The Ground Truth row's windows are one segment long, so its profile is drawn as its mean (the dashed line).

    Args:
        results: what `compare` returned (rows with ``accel_profile``, ``config`` with ``seam_frames``, ``fps``).
        directory: the folder of the figure.

    Returns:
        The written file.
    """
    profiles = {_title(m, s): np.asarray(s["accel_profile"]) for m, s in results["methods"].items()}
    gt = results["ground_truth"].get("accel_profile")
    config = results["config"]
    return plot_seam_profile(profiles, config["seam_frames"], config["fps"], Path(directory) / "seams.png",
                             reference=float(np.mean(gt)) if gt else None)
