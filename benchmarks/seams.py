"""Seams under each stitching: the seam/interior acceleration ratio, the seam percentile, PJ and AUJ.

With `dpa-motion transition`'s settings on the shipped model (K = 6 segments of 30 frames, overlap 15, EDGE's DDIM,
50 steps, the CLI's M-DPA knobs, the x0 estimates' rotations projected), everyday to each of the other classes,
seeds 0..S-1, every method, every stitching (`STITCHINGS`: `copy`, `average`, `crossfade` with the linear and the
raised-cosine ramp, and without the projection). Real clips of the same
length (the embedded data, both splits, no looped clips) are measured the same way at the same seam frames.
The Ground Truth row (PJ, AUJ, the seam percentile) is the evaluation's: real 30-frame windows at their centre,
drawn half from the source class and half from each target (the class mix of the transitions), which also give the
reference distribution of frame-to-frame velocity jumps and the jerk level ``c``.

Measures (`protocol`): ``ratio``, the root-relative joint acceleration within 2 frames of each seam over
the rest of the sequence (per sequence; median and worst over pairs and seeds); ``pct``, the median percentile of
the seam velocity jumps in the data's frame-to-frame jumps; ``PJ`` / ``AUJ``, FlowMDM's peak jerk and area under
the jerk in 30-frame windows centred on the seams (m / frame^3), AUJ against the real clips' level ``c``.

    python benchmarks/seams.py --seeds 8 --stitchings crossfade crossfade-unprojected  # the default, and before
    python benchmarks/seams.py --seeds 4 --stitchings copy average crossfade-linear crossfade-unprojected \
        crossfade --methods mdpa sine linear --name seams_stitchings                # the stitchings side by side

(every (method, stitching, pair) is one sample() call of a batch of ``--seeds`` sequences, generator seeded 0).

writes ``benchmarks/results/NAME.json`` and ``NAME.md`` (and prints the table).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from dpa_edge.cli import DEFAULT_SEGMENTS, class_id, load_motion_model
from dpa_edge.data import embedded_windows
from dpa_edge.evaluation.classifier import window_positions
from dpa_edge.evaluation.protocol import (
    area_under_jerk,
    jerk_curve,
    jerk_level,
    peak_jerk,
    seam_acceleration_ratio,
    seam_frames,
    seam_metrics,
    velocity_jumps,
)
from dpa_edge.generation.methods import METHODS, make_guidance
from dpa_edge.generation.sampler import edge_sampling_preset, null_condition
from dpa_edge.model.assembly import assemble_motion
from dpa_edge.model.representation import FPS

STITCHINGS = {"copy": ("copy", "cosine", True), "average": ("average", "cosine", True),
              "crossfade-linear": ("crossfade", "linear", True), "crossfade": ("crossfade", "cosine", True),
              "crossfade-unprojected": ("crossfade", "cosine", False)}
"""Name -> (stitching, blend window, whether the x0 estimates' rotations are projected): ``crossfade`` is
`dpa-motion`'s default; ``crossfade-unprojected`` the default before the projection."""
SOURCE = "everyday"


def generate(motion_model, method: str, stitching: str, window: str, target: str, seeds: int, K: int,
             steps: int, project: bool = True) -> np.ndarray:
    """(seeds, T, J, 3) joints of everyday -> target: one batch of `seeds` sequences, generator seeded 0."""
    guidance = make_guidance(method, stitching=stitching).new(blend_window=window)
    preset = edge_sampling_preset(motion_model.model, normalizer=motion_model.normalizer)
    if not project:
        preset.sampler.denoised_fn = None
    result = preset.sampler.sample(
        torch.tensor(class_id(motion_model, SOURCE)), torch.tensor(class_id(motion_model, target)),
        null_condition(motion_model.model), num_segments=K, batch_size=seeds,
        feature_dim=motion_model.model.config.nfeats, guidance=guidance, num_inference_steps=steps, eta=preset.eta,
        generator=torch.Generator().manual_seed(0), progress=False)
    out = []
    for segments in result.segments:
        segments = motion_model.normalizer.unnormalize(segments.to(torch.float32))
        out.append(assemble_motion(segments, preset.sampler.overlap).joints.numpy())
    return np.stack(out)


def scores(joints: np.ndarray, seams: list[int], data_jumps: np.ndarray, level: float) -> dict:
    ratio = seam_acceleration_ratio(joints, seams, FPS)
    curve = jerk_curve(joints, seams)
    jumps = seam_metrics(joints, seams, data_jumps, FPS)
    return {"ratio_median": ratio["median"], "ratio_worst": float(np.nanmax(ratio["ratios"])),
            "ratio_p90": float(np.nanpercentile(ratio["ratios"], 90)), "ratios": [float(r) for r in ratio["ratios"]],
            "seam_percentile_median": jumps["seam_percentile_median"], "pj": peak_jerk(curve),
            "auj": area_under_jerk(curve, level)}


def real_clips(length: int) -> np.ndarray:
    """(N, length, J, 3) joints of real windows of `length` frames (both splits, looped clips not tiled)."""
    parts = [window_positions(embedded_windows(split, window=length, stride=length // 2, wrap_seconds=0,
                                                min_train_windows=0)).numpy() for split in ("train", "test")]
    return np.concatenate(parts)


def ground_truth_windows(length: int, targets: list[str], per_class: int = 200, seed: int = 0) -> np.ndarray:
    """(2 * per_class * len(targets), length, J, 3): for each target, `per_class` windows of the source class and
    `per_class` of the target (both splits, the embedded data's own rules; drawn with replacement where fewer)."""
    sets = [embedded_windows(split, window=length) for split in ("train", "test")]
    positions = np.concatenate([window_positions(w).numpy() for w in sets])
    names = [c for w in sets for c in (w.classes[i] for i in w.labels.tolist())]
    rng = np.random.default_rng(seed)
    picks = []
    for target in targets:
        for name in (SOURCE, target):
            pool = np.flatnonzero(np.array(names) == name)
            picks.append(rng.choice(pool, per_class, replace=len(pool) < per_class))
    return positions[np.concatenate(picks)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--segments", type=int, default=DEFAULT_SEGMENTS)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--stitchings", nargs="+", choices=list(STITCHINGS), default=list(STITCHINGS))
    parser.add_argument("--methods", nargs="+", choices=list(METHODS), default=list(METHODS))
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--name", default="seams", help="the output files' stem (default %(default)s)")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    motion_model = load_motion_model(None)
    L = motion_model.model.config.seq_len
    seams = seam_frames(args.segments, L, L // 2)
    length = L + (args.segments - 1) * (L - L // 2)
    real = real_clips(length)
    targets = [c for c in motion_model.classes if c != SOURCE]
    gt = ground_truth_windows(L, targets)
    data_jumps = velocity_jumps(gt, FPS)
    level = jerk_level(gt)
    ratio = seam_acceleration_ratio(real, seams, FPS)
    gt_jumps = seam_metrics(gt, [L // 2], data_jumps, FPS)
    gt_curve = jerk_curve(gt, [L // 2])
    rows = {"real clips": {"ratio_median": ratio["median"], "ratio_worst": float(np.nanmax(ratio["ratios"])),
                           "ratio_p90": float(np.nanpercentile(ratio["ratios"], 90)),
                           "ratio_worst_pair": float("nan"),
                           "seam_percentile_median": gt_jumps["seam_percentile_median"], "pj": peak_jerk(gt_curve),
                           "auj": area_under_jerk(gt_curve, level)}}
    for name in args.stitchings:
        stitching, window, project = STITCHINGS[name]
        for method in args.methods:
            joints = [generate(motion_model, method, stitching, window, target, args.seeds, args.segments,
                               args.steps, project) for target in targets]
            row = scores(np.concatenate(joints), seams, data_jumps, level)
            row["ratio_worst_pair"] = max(seam_acceleration_ratio(j, seams, FPS)["median"] for j in joints)
            rows[f"{name} / {method}"] = row
            print(f"{name:>16} {method:>9}: " + _line(rows[f"{name} / {method}"]), flush=True)
    config = {"segments": args.segments, "segment_length": L, "overlap": L // 2, "steps": args.steps,
              "seeds": args.seeds, "pairs": [f"{SOURCE}->{t}" for t in targets], "seam_frames": seams,
              "real_clips": int(real.shape[0]), "gt_windows": int(gt.shape[0]), "jerk_level": level,
              "seconds": time.perf_counter() - start}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.name}.json").write_text(json.dumps({"config": config, "rows": rows}, indent=1))
    table = _markdown(config, rows)
    (args.out / f"{args.name}.md").write_text(table)
    print(table)
    return 0


def _line(s: dict) -> str:
    return (f"ratio {s['ratio_median']:.2f} (worst pair {s['ratio_worst_pair']:.2f}, p90 {s['ratio_p90']:.2f}) "
            f"pct {s['seam_percentile_median']:.0f} PJ {s['pj']:.4f} AUJ {s['auj']:.3f}")


def _markdown(config: dict, rows: dict) -> str:
    real = rows["real clips"]
    lines = ["# Seams under each stitching (`python benchmarks/seams.py`)", "",
             f"K = {config['segments']} segments of {config['segment_length']} frames, overlap {config['overlap']}, "
             f"{config['steps']} steps, seeds 0..{config['seeds'] - 1}, pairs {', '.join(config['pairs'])}; "
             f"seams at frames {config['seam_frames']}. Real clips (ratio): {config['real_clips']} windows of the "
             f"same length; Ground Truth (PJ, AUJ, seam pct): {config['gt_windows']} real 30-frame windows, half "
             f"source, half target, at their centre; jerk level c = {config['jerk_level']:.5f} m/frame^3; "
             f"{config['seconds']:.0f} s. Ratio: per sequence, median over pairs x seeds, the worst pair's median "
             "and the 90th percentile of sequences.", "",
             "| stitching / method | seam/interior accel. | worst pair | p90 | seam pct (median) | PJ | PJ / GT "
             "| AUJ |",
             "|---|---|---|---|---|---|---|---|"]
    for name, s in rows.items():
        label = "real clips / Ground Truth" if name == "real clips" else name
        lines.append(f"| {label} | {s['ratio_median']:.2f} | {s['ratio_worst_pair']:.2f} | {s['ratio_p90']:.2f} | "
                     f"{s['seam_percentile_median']:.0f} | {s['pj']:.4f} | {s['pj'] / real['pj']:.2f} | "
                     f"{s['auj']:.3f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
