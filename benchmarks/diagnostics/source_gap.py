"""Does M-DPA's rank follow the source's guidance gap? The protocol from the calmest source and the farthest.

The energy's minimum for a segment between source A and target B lies near ``w = |A-U|^2 / (|A-U|^2 + |B-U|^2)``
(`guidance_gap.py`): toward the source when the source's conditional prediction is the closer one to the
unconditional (everyday, the paper's source), toward the target when it is the farther one (dance on the shipped
model, 5.6-7.1 x everyday's gap). This runs Linear, Sigmoid, Sine and M-DPA (the evaluation's knobs) from each
source to every other class, with the protocol of `sweep_mdpa.py` (training-split GT, sequence seeds from
`SWEEP_SEED`, guidance scale 2 for every method), both gradualness instruments, and reports per row the FIDs, the
share of windows the classifier calls the source, the target probability at the end, the rise against linear's
and the last-step weights.

    OMP_NUM_THREADS=1 torchrun --nproc_per_node 2 benchmarks/diagnostics/source_gap.py --num-clips 300

writes ``benchmarks/diagnostics/results/source_gap.{json,md}``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: sweep_mdpa
from sweep_mdpa import SWEEP_SEED, format_cell, validation_inputs  # noqa: E402

from dpa_edge.evaluation import compare as evaluate  # noqa: E402
from dpa_edge.generation.methods import DEFAULT_MDPA, SCHEDULE_METHODS  # noqa: E402

METHODS = (*SCHEDULE_METHODS, "mdpa")
SOURCES = ("everyday", "dance")


def run(bundle, windows, classifier, fine_classifier, num_clips: int, sources: tuple[str, ...]) -> dict | None:
    """Every method from every source; None on processes other than the main one."""
    start = time.perf_counter()
    rows = {}
    for source in sources:
        config = evaluate.CompareConfig(num_clips=num_clips, seed=SWEEP_SEED, source=source, methods=METHODS)
        methods = evaluate.compare(*bundle, windows, classifier, config, fine_classifier=fine_classifier)["methods"]
        for method, s in methods.items():  # compare adds each row's gradualness against linear's
            rows[f"{method} (from {source})"] = {
                "source": source, "method": method, "fid_k": s["fid_k"], "fid_m": s["fid_m"],
                "source_share": s["clip_classes"][source], "target_prob_end": s["target_prob_end"],
                "rise_ratio": s.get("rise_ratio"), "gradual": s.get("gradual"),
                "fine_rise_ratio": s["fine"].get("rise_ratio"), "fine_gradual": s["fine"].get("gradual"),
                "energy_total": s["energy_total"], "final_weights": s["weights_per_step"][-1],
            }
    if not evaluate.process_state().is_main_process:
        return None
    config = {"num_clips": num_clips, "seed": SWEEP_SEED, "gt_split": "train", "guidance_scale": 2.0,
              "num_segments": evaluate.CompareConfig().num_segments, "mdpa": DEFAULT_MDPA.as_dict(),
              "seconds": time.perf_counter() - start}
    return {"config": config, "rows": rows}


def write_markdown(result: dict, path: Path) -> Path:
    config = result["config"]
    lines = ["# M-DPA from the calmest source and from the farthest one", "",
             f"{config['num_clips']} clips per row, K = {config['num_segments']}, seeds from {config['seed']}, GT = "
             f"training split, guidance scale {config['guidance_scale']} for all, M-DPA `{config['mdpa']}`; "
             f"{config['seconds']:.0f} s. Each source goes to every other class; source share = generated windows the "
             "classifier assigns to the source; rise/lin with the 30-frame and the 10-frame classifier.", "",
             "| row | FID_k | FID_m | source share | P_tgt(T) | rise/lin 30 f | rise/lin 10 f | gradual (10 f) "
             "| energy | final w |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in result["rows"].items():
        cells = [r["fid_k"], r["fid_m"], r["source_share"], r["target_prob_end"], r["rise_ratio"],
                 r["fine_rise_ratio"], r["fine_gradual"], r["energy_total"], r["final_weights"]]
        lines.append(f"| {name} | " + " | ".join(format_cell(c) for c in cells) + " |")
    path.write_text("\n".join(lines + [""]))
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--num-clips", type=int, default=300)
    parser.add_argument("--model", type=Path, help="model folder (default: the shipped default)")
    parser.add_argument("--classifier", type=Path, default=evaluate.DEFAULT_CLASSIFIER_DIR,
                        help="classifier folder (loaded, or trained and saved; default: the shipped one)")
    parser.add_argument("--fine-classifier", type=Path, default=evaluate.DEFAULT_FINE_CLASSIFIER_DIR,
                        help="10-frame classifier folder (loaded, or trained; default: the shipped one)")
    parser.add_argument("--sources", nargs="+", default=list(SOURCES), help="source classes (default %(default)s)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    bundle, windows, classifier = validation_inputs(args.model, args.classifier, args.threads)
    unknown = sorted(set(args.sources) - set(bundle[2]))
    if unknown:
        parser.error(f"unknown source class(es) {unknown}; the model's classes are {list(bundle[2])}")
    fine = evaluate.load_classifier(args.fine_classifier, windows, frames=10)
    result = run(bundle, windows, classifier, fine, args.num_clips, tuple(args.sources))
    if result is None:
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    evaluate.write_json(result, args.out / "source_gap.json")
    print(write_markdown(result, args.out / "source_gap.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
