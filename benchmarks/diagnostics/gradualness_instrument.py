"""Can the gradualness rule tell a collapse from a ramp? The table's instrument against a finer one.

The comparison's transition curves slide the 30-frame classifier (`dpa_edge/pretrained/classifier`) along each
sequence, and the rule asks the rise (10 % to 90 %) of the per-pair mean curves to span at least half of
linear's (`protocol.gradualness`). A 30-frame window averages over a whole segment, so the hard switch
(``step``) rises over about as many frames as a ramp and passes. This trains a classifier on short sub-windows
of the training split (``--frames``, default 10; saved in ``--fine-classifier``, the evaluation's
``--fine-classifier``), slides it with that window and scores Linear, Sine, the hard
switch and M-DPA (the evaluation's knobs) with both instruments: the per-pair mean-curve rise (the table's),
the median per-sequence rise, both against linear's, and the rule. It is ``dpa_edge.evaluation.compare.compare`` with
``fine_classifier`` (sequence seeds from ``--seed``), read for these columns.

    OMP_NUM_THREADS=1 torchrun --nproc_per_node 2 benchmarks/diagnostics/gradualness_instrument.py --num-clips 500

writes ``benchmarks/diagnostics/results/gradualness_instrument.{json,md}``.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import torch

from dpa_edge.data.windows import cut_windows, embedded_windows
from dpa_edge.evaluation import compare as evaluate
from dpa_edge.evaluation.classifier import accuracy
from dpa_edge.evaluation.protocol import GRADUAL_FRACTION
from dpa_edge.model.pretrained import load_pretrained

METHODS = ("linear", "sine", "step", "mdpa")
KEPT = ("rise_frames", "rise_frames_median", "max_drop", "monotone", "target_prob_end")


def instrument_rows(results: dict) -> dict:
    """Per instrument and method: `compare`'s transition scores and the rule on mean curves and on medians."""
    methods = results["methods"]
    views = {"table": methods, "fine": {m: s["fine"] for m, s in methods.items()}}
    out = {}
    for name, view in views.items():
        linear_median = view["linear"]["rise_frames_median"]
        out[name] = {}
        for method, s in view.items():
            ratio = s["rise_frames_median"] / linear_median
            out[name][method] = {**{k: s[k] for k in KEPT}, "rise_ratio": s["rise_ratio"], "gradual": s["gradual"],
                                 "rise_ratio_median": ratio,
                                 "gradual_median": bool(s["monotone"] and math.isfinite(ratio)
                                                        and ratio >= GRADUAL_FRACTION)}
    return out


def write_markdown(result: dict, path: Path) -> Path:
    """The two instruments side by side."""
    lines = [
        "# Gradualness rule: the table's 30-frame instrument against a finer one",
        "",
        f"Command: `{result['command']}` ({result['seconds']:.0f} s). {result['num_clips']} clips "
        f"({result['sequences']} sequences of K = {result['num_segments']}), sequence seeds from {result['seed']}, "
        "the evaluation's sampler, pairs and M-DPA knobs; the rule: rise >= 0.5 x linear's and the mean curve "
        "monotone (drop <= 0.1).",
        "",
        "Held-out accuracy on the test split's sub-windows of the short instrument's length:",
        "",
    ]
    for name, acc in result["accuracy"].items():
        lines.append(f"- {name}: balanced accuracy {acc['balanced_accuracy']:.3f} (accuracy {acc['accuracy']:.3f})")
    lines += ["", "| instrument | method | rise (mean curves) | / linear | rise (median per sequence) | / linear | "
                  "drop | P_tgt(T) | gradual (mean curves) | gradual (medians) |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for name, rows in result["instruments"].items():
        for method, s in rows.items():
            lines.append(f"| {name} | {method} | {s['rise_frames']:.1f} | {s['rise_ratio']:.2f} | "
                         f"{s['rise_frames_median']:.1f} | {s['rise_ratio_median']:.2f} | {s['max_drop']:.3f} | "
                         f"{s['target_prob_end']:.2f} | {'yes' if s['gradual'] else 'no'} | "
                         f"{'yes' if s['gradual_median'] else 'no'} |")
    path.write_text("\n".join(lines) + "\n")
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--num-clips", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", type=int, default=10, help="the short instrument's window (frames)")
    parser.add_argument("--model", type=Path, help="model folder (default: the shipped default)")
    parser.add_argument("--classifier", type=Path, default=evaluate.DEFAULT_CLASSIFIER_DIR,
                        help="the table's classifier folder (loaded, or trained and saved; default: the shipped one)")
    parser.add_argument("--fine-classifier", type=Path, default=evaluate.DEFAULT_FINE_CLASSIFIER_DIR,
                        help="the short instrument's folder (loaded, or trained on --frames pieces and saved)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    loaded = load_pretrained(args.model)  # None: the shipped default
    bundle = (loaded.model, loaded.normalizer, loaded.classes)
    length = loaded.model.config.seq_len
    train, test = (embedded_windows(split, window=length) for split in ("train", "test"))
    table = evaluate.load_classifier(args.classifier, train)
    short = evaluate.load_classifier(args.fine_classifier, train, frames=args.frames)
    config = evaluate.CompareConfig(num_clips=args.num_clips, seed=args.seed, methods=METHODS)
    results = evaluate.compare(*bundle, test, table, config, short)
    if not evaluate.process_state().is_main_process:
        return 0
    processes = evaluate.process_state().num_processes  # the results depend on it (evaluate's docstring)
    launcher = "OMP_NUM_THREADS=1 " + (f"torchrun --nproc_per_node {processes}" if processes > 1 else "python")
    held_out = cut_windows(test, args.frames)
    instruments = {f"{table.config.window} frames (the table's)": table, f"{args.frames} frames": short}
    rows = instrument_rows(results)
    result = {
        "command": launcher + " benchmarks/diagnostics/gradualness_instrument.py "
                   f"--num-clips {args.num_clips} --seed {args.seed} --frames {args.frames} --classifier "
                   f"{args.classifier} --fine-classifier {args.fine_classifier}"
                   + (f" --model {args.model}" if args.model else ""),
        "num_clips": args.num_clips, "seed": args.seed, "num_segments": config.num_segments,
        "sequences": results["config"]["num_sequences"], "frames": args.frames,
        "accuracy": {name: accuracy(c, held_out) for name, c in instruments.items()},
        "instruments": dict(zip(instruments, (rows["table"], rows["fine"]))),
    }
    result["seconds"] = time.perf_counter() - start
    args.out.mkdir(parents=True, exist_ok=True)
    evaluate.write_json(result, args.out / "gradualness_instrument.json")
    print(write_markdown(result, args.out / "gradualness_instrument.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
