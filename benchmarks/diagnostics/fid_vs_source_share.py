"""What per-window FID measures on the shipped model: the share of source-like windows, not the transition.

Runs the heuristic schedules, the hard switch (`step`, the collapse reference) and M-DPA (the evaluation's
knobs, and with the overlap cost alone) under the paper's pins (target = the last segment) and with the target
held over the last two segments for every method (`CompareConfig.hold_target`: the whole last window is the
target, symmetric with the source). Same protocol as `sweep_mdpa.py`: training-split GT, sequence seeds from
`SWEEP_SEED`, guidance scale 2 for every method. Per row: FID_k, FID_m, the fraction of generated windows the
classifier calls the source class, the target probability of the last window, the rise against linear's and
the final-step weights, and both FIDs against training windows with the row's own class mix (share-matched: the
mix taken out, how data-like the windows are left); then the rank correlation of each FID with the source share
and with the control energy (the paper's premise: lower energy, closer to the data).

    OMP_NUM_THREADS=1 torchrun --nproc_per_node 2 benchmarks/diagnostics/fid_vs_source_share.py --num-clips 600

writes ``benchmarks/diagnostics/results/fid_vs_source_share.{json,md}``; ``--from-json FILE`` rewrites the
markdown (and the correlations) from a written JSON without generating again.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from scipy.stats import spearmanr

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: sweep_mdpa
from sweep_mdpa import SWEEP_SEED, format_cell, validation_inputs  # noqa: E402

from dpa_edge.evaluation import compare as evaluate  # noqa: E402
from dpa_edge.generation.methods import DEFAULT_MDPA, DIAGNOSTIC_METHODS, SCHEDULE_METHODS  # noqa: E402

SCHEDULES = (*SCHEDULE_METHODS, *DIAGNOSTIC_METHODS, "mdpa")
FIDS = ("fid_k", "fid_m", "fid_k_matched", "fid_m_matched")
OVERLAP_ONLY = {**DEFAULT_MDPA.as_dict(), "energy_weight": 0.0}
RUNS = {  # name -> (hold_target, methods, M-DPA knobs)
    "paper pins": (1, SCHEDULES, DEFAULT_MDPA.as_dict()),
    "paper pins, overlap cost only": (1, ("mdpa",), OVERLAP_ONLY),
    # step's weights (0, 1, 1, ...) are the same under both pins: run once.
    "target held 2 segments": (2, tuple(m for m in SCHEDULES if m != "step"), DEFAULT_MDPA.as_dict()),
}


def run(bundle, windows, classifier, num_clips: int) -> dict | None:
    """Every row of `RUNS`; None on processes other than the main one."""
    start = time.perf_counter()
    rows, linear = {}, {}
    for name, (hold, methods, mdpa) in RUNS.items():
        config = evaluate.CompareConfig(num_clips=num_clips, seed=SWEEP_SEED, methods=methods, mdpa=dict(mdpa),
                                        hold_target=hold, share_matched=True)
        results = evaluate.compare(*bundle, windows, classifier, config)
        source = results["config"]["pairs"][0].split("->")[0]
        for method, s in results["methods"].items():
            linear.setdefault(hold, results["methods"].get("linear"))
            if "rise_ratio" not in s and linear.get(hold) is not None:
                s.update(evaluate.gradualness(s, linear[hold]))
            rows[f"{method} ({name})"] = {
                "hold_target": hold, "method": method, "mdpa": mdpa if method == "mdpa" else None,
                "fid_k": s["fid_k"], "fid_m": s["fid_m"], "fid_k_matched": s["fid_k_matched"],
                "fid_m_matched": s["fid_m_matched"], "source_share": s["clip_classes"][source],
                "target_prob_end": s["target_prob_end"], "rise_ratio": s.get("rise_ratio"),
                "gradual": s.get("gradual"), "energy_total": s["energy_total"],
                "final_weights": s["weights_per_step"][-1],
            }
    if not evaluate.process_state().is_main_process:
        return None
    config = {"num_clips": num_clips, "seed": SWEEP_SEED, "gt_split": "train", "guidance_scale": 2.0,
              "num_segments": evaluate.CompareConfig().num_segments, "seconds": time.perf_counter() - start}
    return {"config": config, "rows": rows, **correlations(rows)}


def correlations(rows: dict) -> dict:
    """Spearman rank correlation over the rows of each FID with the source share and with the control energy."""
    def rho(column: str) -> dict:
        values = [r[column] for r in rows.values()]
        return {key: float(spearmanr(values, [r[key] for r in rows.values()]).statistic) for key in FIDS}
    return {"spearman_with_source_share": rho("source_share"), "spearman_with_energy": rho("energy_total")}


def _correlation_line(against: str, rho: dict, count: int, remark: str = "") -> str:
    return (f"Spearman rank correlation with the {against} over the {count} rows: FID_k {rho['fid_k']:.2f}, FID_m "
            f"{rho['fid_m']:.2f}; share-matched FID_k {rho['fid_k_matched']:.2f}, FID_m {rho['fid_m_matched']:.2f}"
            f"{remark}.")


def write_markdown(result: dict, path: Path) -> Path:
    config = result["config"]
    lines = ["# Per-window FID against the share of source-like windows", "",
             f"{config['num_clips']} clips per row, K = {config['num_segments']}, seeds from {config['seed']}, "
             f"GT = training split, guidance scale {config['guidance_scale']} for all; {config['seconds']:.0f} s. "
             "source share = generated windows the classifier assigns to the source class; held = segments at "
             "the end held at the target for every method; FID sm = against training windows drawn with the class "
             "mix the classifier reads in the row's own windows (`CompareConfig.share_matched`).", "",
             "| row | held | FID_k | FID_m | FID_k sm | FID_m sm | source share | P_tgt(T) | rise/lin | gradual | "
             "energy | final w |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in result["rows"].items():
        cells = [r["hold_target"], r["fid_k"], r["fid_m"], r["fid_k_matched"], r["fid_m_matched"],
                 r["source_share"], r["target_prob_end"],
                 r["rise_ratio"], r["gradual"], r["energy_total"], r["final_weights"]]
        lines.append(f"| {name} | " + " | ".join(format_cell(c) for c in cells) + " |")
    count = len(result["rows"])
    lines += ["", _correlation_line("source share", result["spearman_with_source_share"], count), "",
              _correlation_line("control energy", result["spearman_with_energy"], count,
                                " (negative: the lower a row's energy, the worse its FID)"), ""]
    path.write_text("\n".join(lines))
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--num-clips", type=int, default=600)
    parser.add_argument("--model", type=Path, help="model folder (default: the shipped default)")
    parser.add_argument("--classifier", type=Path, default=evaluate.DEFAULT_CLASSIFIER_DIR,
                        help="classifier folder (loaded, or trained and saved; default: the shipped one)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--from-json", type=Path,
                        help="a written result: recompute the correlations, rewrite both files")
    args = parser.parse_args(argv)
    if args.from_json is not None:
        if not args.from_json.is_file():
            parser.error(f"--from-json: no file {args.from_json}")
        result = json.loads(args.from_json.read_text())
        result.update(correlations(result["rows"]))
    else:
        result = run(*validation_inputs(args.model, args.classifier, args.threads), args.num_clips)
    if result is None:
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    evaluate.write_json(result, args.out / "fid_vs_source_share.json")
    print(write_markdown(result, args.out / "fid_vs_source_share.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
