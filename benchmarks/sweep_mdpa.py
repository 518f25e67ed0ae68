"""Validation sweep of M-DPA's own knobs (lam, energy_weighting, trust_region, init) on the training split.

Fairness rules (evaluation issue): the ground truth is the *training* split, the sequence seeds start at
`SWEEP_SEED` (the evaluation uses 0..N/K), every setting and baseline shares one guidance scale (EDGE's 2),
sampler, stitching and seeds, and only M-DPA's knobs change. A setting is admissible only when its transition
stays gradual: the mean target-probability curve rises (10% -> 90%) over at least half the frames of the
linear schedule's and is monotone within the tolerance; among admissible settings the one with the lowest
mean of FID_k and FID_m relative to the best heuristic on each (Linear, Sigmoid, Sine) wins.

    python benchmarks/sweep_mdpa.py --num-clips 100

writes ``benchmarks/results/sweep_mdpa{,_crossfade}.{json,md}`` (the other stitchings and guidance scales:
``benchmarks/diagnostics/results/sweep_mdpa_{average,g<scale>}.*``) (``torchrun
--nproc_per_node P benchmarks/sweep_mdpa.py ...`` shards the generation over P CPU processes). The
classifier is the shipped one (`dpa_edge.evaluation.instruments.DEFAULT_CLASSIFIER_DIR`) unless ``--classifier DIR``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from dpa_edge.data import embedded_windows
from dpa_edge.evaluation import compare as evaluate
from dpa_edge.generation.methods import DEFAULT_MDPA, SCHEDULE_METHODS
from dpa_edge.generation.sampler import DEFAULT_STITCHING
from dpa_edge.model.pretrained import load_pretrained
from dpa_guidance.stitching import STITCHINGS

SWEEP_SEED = 1_000_000
BASELINES = SCHEDULE_METHODS
BASE = {"lam": 1.0, "energy_weighting": "ddim", "trust_region": 0.2, "init": "ramp"}
# ``default`` is ControlEnergyGuidance's own defaults; one knob at a time around it, plus trust=none (the global
# minimiser, which docs/method.md explains can collapse the transition).
SETTINGS = {
    "default": BASE,
    "lam=0.1": {**BASE, "lam": 0.1},
    "lam=10": {**BASE, "lam": 10.0},
    "weighting=none": {**BASE, "energy_weighting": "none"},
    "weighting=kl": {**BASE, "energy_weighting": "kl"},
    "trust=0.1": {**BASE, "trust_region": 0.1},
    "trust=0.4": {**BASE, "trust_region": 0.4},
    "trust=none": {**BASE, "trust_region": None},
    "init=constant": {**BASE, "init": "constant"},
    # Not in the recorded sweep (a later pilot): a prior toward the best heuristic's schedule.
    "prior=sine:0.3": {**BASE, "trust_region": None, "prior_weight": 0.3, "reference_schedule": "sine"},
    "prior=sine:3": {**BASE, "trust_region": None, "prior_weight": 3.0, "reference_schedule": "sine"},
    # The evaluation's knobs, and the junction cost on top of them (the seamless issue).
    "evaluation": DEFAULT_MDPA.as_dict(),
    "junction=1": {**DEFAULT_MDPA.as_dict(), "junction_weight": 1.0},
    "junction=10": {**DEFAULT_MDPA.as_dict(), "junction_weight": 10.0},
    "junction=100": {**DEFAULT_MDPA.as_dict(), "junction_weight": 100.0},
}
KEPT = ("fid_k", "fid_m", "div_k", "div_m", "num_gt", "num_generated", "source_prob_start", "target_prob_end",
        "rise_frames", "rise_frames_median", "rise_pairs", "per_pair", "max_drop", "monotone", "transition_rate",
        "seam_percentile", "seam_ratio", "energy_total", "overlap_cost_total", "weights_per_step", "curve")


def validation_inputs(model: Path | None, classifier: Path | None, threads: int) -> tuple:
    """``(model bundle, training windows, classifier)``: what a training-split validation run needs."""
    torch.set_num_threads(threads)
    loaded = load_pretrained(model)  # None: the shipped default
    bundle = (loaded.model, loaded.normalizer, loaded.classes)
    windows = embedded_windows("train", window=loaded.model.config.seq_len)
    return bundle, windows, evaluate.load_classifier(classifier, windows)


def _run(bundle, windows, classifier, num_clips: int, methods: tuple[str, ...], mdpa: dict,
         stitching: str = DEFAULT_STITCHING, guidance_scale: float = 2.0) -> dict:
    config = evaluate.CompareConfig(num_clips=num_clips, seed=SWEEP_SEED, methods=methods, mdpa=mdpa,
                                    stitching=stitching, guidance_scale=guidance_scale)
    results = evaluate.compare(*bundle, windows, classifier, config)
    return {m: {k: s[k] for k in KEPT} for m, s in results["methods"].items()}


def _relative_fid(scores: dict, baselines: dict) -> float:
    """Mean of FID_k and FID_m, each over the best heuristic's (below 1: better than every heuristic)."""
    best = {k: min(b[k] for b in baselines.values()) for k in ("fid_k", "fid_m")}
    return 0.5 * (scores["fid_k"] / best["fid_k"] + scores["fid_m"] / best["fid_m"])


def sweep(bundle, windows, classifier, num_clips: int, names: list[str], stitching: str = DEFAULT_STITCHING,
          guidance_scale: float = 2.0) -> dict | None:
    """Every setting of `names` against the baselines, all at one `guidance_scale`; None on processes other than
    the main one."""
    start = time.perf_counter()
    baselines = _run(bundle, windows, classifier, num_clips, BASELINES, BASE, stitching, guidance_scale)
    runs = {name: _run(bundle, windows, classifier, num_clips, ("mdpa",), SETTINGS[name], stitching, guidance_scale)
            for name in names}
    if not evaluate.process_state().is_main_process:
        return None
    linear = baselines["linear"]
    settings = {}
    for name in names:
        scores = runs[name]["mdpa"]
        scores.update(evaluate.gradualness(scores, linear))
        scores["admissible"] = scores["gradual"]
        scores["relative_fid"] = _relative_fid(scores, baselines)
        settings[name] = {"mdpa": SETTINGS[name], **scores}
        print(f"{name:>16}: FID_k {scores['fid_k']:.4g} FID_m {scores['fid_m']:.4g} rise {scores['rise_frames']} "
              f"drop {scores['max_drop']:.3g} admissible {scores['admissible']}", flush=True)
    admissible = {n: s for n, s in settings.items() if s["admissible"]}
    chosen = min(admissible, key=lambda n: admissible[n]["relative_fid"]) if admissible else None
    config = {"num_clips": num_clips, "seed": SWEEP_SEED, "gt_split": "train", "guidance_scale": guidance_scale,
              "num_segments": evaluate.CompareConfig().num_segments, "seconds": time.perf_counter() - start,
              "stitching": stitching,
              "rule": "admissible = monotone mean curve (drop <= 0.1) and rise >= 0.5 x linear's over the pairs "
                      "where both rise (evaluate.gradualness); "
                      "chosen = lowest mean of FID_k and FID_m, each over the best heuristic's"}
    return {"config": config, "baselines": baselines, "settings": settings, "chosen": chosen,
            "chosen_mdpa": SETTINGS[chosen] if chosen else None}


def format_cell(value) -> str:
    """A markdown table cell of the benchmarks: ``-`` for None, 4 significant digits, lists as ``a / b / c``."""
    if value is None:
        return "-"
    if isinstance(value, list):
        return " / ".join(f"{v:.2f}" for v in value)
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def write_markdown(result: dict, path: Path) -> Path:
    config = result["config"]
    lines = ["# M-DPA validation sweep (training split)", "",
             f"{config['num_clips']} clips per setting, K = {config['num_segments']}, seeds from {config['seed']}, "
             f"GT = training split, guidance scale {config['guidance_scale']} for all, "
             f"stitching {config.get('stitching', 'copy')}; "
             f"{config['seconds']:.0f} s. Rule: {config['rule']}.", "",
             "| setting | FID_k | FID_m | Div_k | Div_m | P_tgt(T) | rise | rise/lin | drop | seam pct | admissible "
             "| rel. FID |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    rows = {**{f"({m})": s for m, s in result["baselines"].items()}, **result["settings"]}
    for name, s in rows.items():
        cells = [s["fid_k"], s["fid_m"], s["div_k"], s["div_m"], s["target_prob_end"], s["rise_frames"],
                 s.get("rise_ratio"), s["max_drop"], s["seam_percentile"], s.get("admissible"), s.get("relative_fid")]
        lines.append(f"| {name} | " + " | ".join(format_cell(c) for c in cells) + " |")
    lines += ["", f"Chosen: **{result['chosen']}** = `{result['chosen_mdpa']}`.", ""]
    path.write_text("\n".join(lines))
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--num-clips", type=int, default=100)
    parser.add_argument("--model", type=Path, help="model folder (default: the shipped default)")
    parser.add_argument("--classifier", type=Path, default=evaluate.DEFAULT_CLASSIFIER_DIR,
                        help="classifier folder (loaded, or trained and saved; default: the shipped one)")
    parser.add_argument("--settings", nargs="+", choices=list(SETTINGS), default=list(SETTINGS))
    parser.add_argument("--stitching", choices=STITCHINGS, default=DEFAULT_STITCHING,
                        help="of every row (writes sweep_mdpa_average.* for 'average')")
    parser.add_argument("--guidance-scale", type=float, default=2.0,
                        help="one CFG weight for every row (EDGE's 2; other values write sweep_mdpa_g<value>.*)")
    parser.add_argument("--out", type=Path,
                        help="output folder (default: benchmarks/results for the validation sweeps under copy and "
                             "crossfade at scale 2, benchmarks/diagnostics/results for the other stitchings/scales)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    if not args.guidance_scale > 0:
        parser.error(f"--guidance-scale must be positive, got {args.guidance_scale}")
    result = sweep(*validation_inputs(args.model, args.classifier, args.threads), args.num_clips, args.settings,
                   args.stitching, args.guidance_scale)
    if result is None:
        return 0
    validation = args.stitching in ("copy", "crossfade") and args.guidance_scale == 2.0
    if args.out is None:
        args.out = Path(__file__).parent / ("results" if validation else "diagnostics/results")
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "sweep_mdpa" + ("" if args.stitching == "copy" else f"_{args.stitching}")
    stem += "" if args.guidance_scale == 2.0 else f"_g{args.guidance_scale:g}"
    evaluate.write_json(result, args.out / f"{stem}.json")
    print(write_markdown(result, args.out / f"{stem}.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
