"""Can the gradualness rule tell a collapse from a ramp? The table's instrument against a finer one.

The comparison's transition curves slide the 30-frame classifier (`benchmarks/results/classifier`) along each
sequence, and the rule asks the rise (10 % to 90 %) of the per-pair mean curves to span at least half of
linear's (`dpa_edge.protocol.gradualness`). A 30-frame window averages over a whole segment, so the hard switch
(``step``) rises over about as many frames as a ramp and passes. This trains a classifier on short sub-windows
of the training split (``--frames``, default 10; saved in ``--fine-classifier``, the evaluation's
``--fine-classifier``), slides it with that window and scores Linear, Sine, the hard
switch and M-DPA (the evaluation's knobs) with both instruments: the per-pair mean-curve rise (the table's),
the median per-sequence rise, both against linear's, and the rule. Same sampler, seeds and pairs as
``dpa_edge.evaluate`` (sequence seeds from ``--seed``); no FIDs.

    OMP_NUM_THREADS=1 torchrun --nproc_per_node 2 benchmarks/gradualness_instrument.py --num-clips 500 \\
        --classifier benchmarks/results/classifier

writes ``benchmarks/results/gradualness_instrument.{json,md}``.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import torch

from dpa_edge import evaluate
from dpa_edge.classifier import accuracy
from dpa_edge.data.windows import cut_windows, embedded_windows
from dpa_edge.protocol import GRADUAL_FRACTION, gradualness, protocol_counts, transition_pairs

METHODS = ("linear", "sine", "step", "mdpa")
KEPT = ("rise_frames", "rise_frames_median", "max_drop", "monotone", "target_prob_end", "transition_rate")


def generate(bundle, config: evaluate.CompareConfig) -> dict[str, list[dict]]:
    """The protocol's long sequences of every method in `config.methods` (gathered on every process)."""
    model, normalizer, classes = bundle
    pairs = transition_pairs(classes)
    length = model.config.seq_len
    _, sequences = protocol_counts(config.num_clips, config.num_segments, length, length // 2, length // 2)
    jobs = [(i, pairs[i % len(pairs)]) for i in range(sequences)]
    state = evaluate.process_state()
    model.to(state.device)
    setup = evaluate._Generation(evaluate._sampler(model, normalizer, config), {c: i for i, c in enumerate(classes)},
                                 evaluate.null_condition(model), model.config.nfeats, config, state.device)
    return {method: evaluate._generate(setup, method, jobs) for method in config.methods}


def score(records: dict[str, list[dict]], normalizer, classifier, config: evaluate.CompareConfig) -> dict:
    """Per method: the transition scores under `classifier` and the rule against linear's (mean curves, medians)."""
    scores = {}
    for method, rows in records.items():
        positions = evaluate._record_positions(rows, normalizer)
        scores[method] = evaluate._transition_scores(positions, rows, classifier, config)
    linear = scores["linear"]
    out = {}
    for method, s in scores.items():
        ratio_median = s["rise_frames_median"] / linear["rise_frames_median"]
        out[method] = {**{k: s[k] for k in KEPT}, **gradualness(s, linear), "rise_ratio_median": ratio_median,
                       "gradual_median": bool(s["monotone"] and math.isfinite(ratio_median)
                                              and ratio_median >= GRADUAL_FRACTION)}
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
    parser.add_argument("--classifier", type=Path, help="the table's classifier folder (loaded, or trained and saved)")
    parser.add_argument("--fine-classifier", type=Path, default=Path(__file__).parent / "results" / "classifier_10f",
                        help="the short instrument's folder (loaded, or trained on --frames pieces and saved)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    bundle = evaluate.load_model(args.model)
    length = bundle[0].config.seq_len
    train, test = (embedded_windows(split, window=length) for split in ("train", "test"))
    table = evaluate.load_classifier(args.classifier, train)
    short = evaluate.load_classifier(args.fine_classifier, train, frames=args.frames)
    config = evaluate.CompareConfig(num_clips=args.num_clips, seed=args.seed, methods=METHODS)
    records = generate(bundle, config)
    if not evaluate.process_state().is_main_process:
        return 0
    processes = evaluate.process_state().num_processes  # the results depend on it (evaluate's docstring)
    launcher = "OMP_NUM_THREADS=1 " + (f"torchrun --nproc_per_node {processes}" if processes > 1 else "python")
    held_out = cut_windows(test, args.frames)
    instruments = {f"{table.config.window} frames (the table's)": table, f"{args.frames} frames": short}
    result = {
        "command": launcher + " benchmarks/gradualness_instrument.py "
                   f"--num-clips {args.num_clips} --seed {args.seed} --frames {args.frames} --classifier "
                   f"{args.classifier} --fine-classifier {args.fine_classifier}"
                   + (f" --model {args.model}" if args.model else ""),
        "num_clips": args.num_clips, "seed": args.seed, "num_segments": config.num_segments,
        "sequences": len(records["linear"]), "frames": args.frames,
        "accuracy": {name: accuracy(c, held_out) for name, c in instruments.items()},
        "instruments": {name: score(records, bundle[1], c, config) for name, c in instruments.items()},
    }
    result["seconds"] = time.perf_counter() - start
    args.out.mkdir(parents=True, exist_ok=True)
    evaluate.write_json(result, args.out / "gradualness_instrument.json")
    print(write_markdown(result, args.out / "gradualness_instrument.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
