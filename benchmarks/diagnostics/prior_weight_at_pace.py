"""Does M-DPA's own objective buy realism at a pace once its prior lets go? The scorecard's M-DPA row, prior weights.

At a chosen pace M-DPA minimises the paper's objective J plus a prior of weight ``prior_weight`` toward the
calibrated weights of the requested profile (`dpa_guidance.pace.CalibratedControlEnergyGuidance`, default 2.5). This
runs the scorecard's M-DPA family alone (`CompareConfig.paced_methods`), tuned to one pace on the tuning seeds as
`dpa-motion compare --paced` does, for each prior weight, and prints its crossing, rise, share-matched FID_k / FID_m
and seam scores: if J preferred realistic motion, a weaker prior would lower the FIDs at the same crossing.

    OMP_NUM_THREADS=1 torchrun --nproc_per_node 2 benchmarks/diagnostics/prior_weight_at_pace.py \\
        --num-clips 256 --pace medium --prior-weights 0.5,2.5,10

writes ``benchmarks/diagnostics/results/prior_weight_at_pace.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

from dpa_edge.cli import load_motion_model
from dpa_edge.evaluation import compare as evaluate
from dpa_edge.evaluation.generate import process_state
from dpa_edge.evaluation.inputs import prepare
from dpa_edge.evaluation.scorecard import PACES, paced_calibration

RESULTS = Path(__file__).parent / "results"
SHOWN = ("crossing", "rise", "fid_k", "fid_m", "pj", "auj", "seam_percentile", "foot_sliding", "jerk_mean")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--num-clips", type=int, default=256)
    parser.add_argument("--pace", choices=list(PACES), default="medium")
    parser.add_argument("--prior-weights", default="0.5,2.5,10", help="comma-separated prior weights")
    parser.add_argument("--out", type=Path, default=RESULTS / "prior_weight_at_pace")
    args = parser.parse_args()
    weights = [float(v) for v in args.prior_weights.split(",")]
    compare_args = evaluate.build_parser().parse_args(["--num-clips", str(args.num_clips), "--methods", "mdpa",
                                                       "--paced", args.pace, "--quiet"])
    loaded = load_motion_model(None)
    base = replace(evaluate.CompareConfig(num_clips=args.num_clips, methods=("mdpa",), paces=(args.pace,)),
                   paced_methods=("mdpa",))
    calibration = paced_calibration(compare_args, base, loaded)
    inputs = prepare(compare_args, base, loaded, lambda *_: None)
    rows, start = {}, time.perf_counter()
    for weight in weights:
        config = replace(base, mdpa=replace(base.mdpa, prior_weight=weight))
        results = evaluate.compare(loaded.model, loaded.normalizer, loaded.classes, inputs.split.test,
                                   inputs.classifier.classifier, config, inputs.fine.classifier, calibration)
        if process_state().is_main_process:
            entry = results["paced"][args.pace]["mdpa"]
            rows[weight] = {"knob": entry["knob"]["value"], **{k: float(entry[k]) for k in SHOWN}}
            print(f"prior weight {weight:g}: " + ", ".join(f"{k} {v:.4g}" for k, v in rows[weight].items()),
                  flush=True)
    if not process_state().is_main_process:
        return
    seconds = time.perf_counter() - start
    lines = [f"# M-DPA at the {args.pace} pace (crossing {PACES[args.pace]:.3g}) by prior weight", "",
             f"`OMP_NUM_THREADS=1 torchrun --nproc_per_node 2 benchmarks/diagnostics/prior_weight_at_pace.py "
             f"--num-clips {args.num_clips} --pace {args.pace} --prior-weights {args.prior_weights}` "
             f"({seconds:.0f} s). Share-matched FIDs, N = {args.num_clips}; knob: the ramp profile's centre.", "",
             "| prior weight | knob | " + " | ".join(SHOWN) + " |", "|---|---|" + "---|" * len(SHOWN)]
    lines += [f"| {w:g} | {r['knob']:.3f} | " + " | ".join(f"{r[k]:.4g}" for k in SHOWN) + " |"
              for w, r in rows.items()]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps({"pace": args.pace, "num_clips": args.num_clips,
                                                         "seconds": seconds, "rows": rows}, indent=1) + "\n")
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
