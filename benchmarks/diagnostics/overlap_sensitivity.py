"""Why M-DPA's overlap cost pulls interior weights toward the source: heads respond less to w than tails.

The overlap cost of seam k compares segment k's x0 tail with segment k+1's x0 head, each at its own weight:
``|w_k b_k - w_k+1 e_k+1 + r_k|^2`` with ``b_k`` (``e_k+1``) the change of the tail (head) from source to target.
When ``e ~ c b`` with ``c < 1``, agreement asks for ``w_k ~ c w_k+1``, a sag toward the segment pinned at 0.
This runs M-DPA with the evaluation's knobs (everyday -> each target class, EDGE's DDIM) and prints, per step,
``|e_k+1| / |b_k|`` on the seams between free segments and the weighted energy's share of the overlap cost in J.
As the control, the same ratio in a single window without stitching (first o frames against the last o, on
unconditional DDIM paths): near 1 there, so the asymmetry comes from stitching, not from the model's positions.

    python benchmarks/diagnostics/overlap_sensitivity.py [--model DIR] [--batch 8] [--segments 5] [--seed 0]
"""

from __future__ import annotations

import argparse

import torch
from guidance_gap import class_predictions_on_unconditional_paths

from dpa_edge.evaluation import compare as evaluate
from dpa_edge.generation.methods import DEFAULT_MDPA
from dpa_edge.model.pretrained import load_pretrained
from dpa_guidance import ControlEnergyGuidance

PICKS = (5, 20, 40, 49)


class RecordingGuidance(ControlEnergyGuidance):
    """M-DPA that records, per step, the head/tail sensitivity ratio per seam and ``c_t E / C`` at its solution."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.records: list[tuple[torch.Tensor, float]] = []

    def choose_weights(self, problem, **kwargs):
        w, info = super().choose_weights(problem, **kwargs)
        B, K, L, o = problem.batch_size, problem.num_segments, problem.segment_length, problem.overlap
        zeros, ones = torch.zeros(B, K, dtype=w.dtype), torch.ones(B, K, dtype=w.dtype)
        dx = problem.x0(ones) - problem.x0(zeros)  # (B, K, L, F): each segment's change from source to target
        tails, heads = dx[:, :-1, L - o :], dx[:, 1:, :o]
        ratio = heads.flatten(2).norm(dim=-1) / tails.flatten(2).norm(dim=-1).clamp_min(1e-12)  # (B, K-1)
        energy, overlap, objective = problem.evaluate(w)
        share = float(((objective - overlap) / overlap.clamp_min(1e-12)).mean())
        self.records.append((ratio.mean(0), share))
        return w, info


def window_halves_ratio(model, num_classes: int, source: int, batch: int, seed: int,
                        steps: int = 50) -> list[list[float]]:
    """Per step and class: |change of the first o frames| / |change of the last o| from the source class to it.

    One window, no stitching, on the states of unconditional DDIM paths (EDGE's sampler).
    """
    o = model.config.seq_len // 2
    ratios = []
    for _, out in class_predictions_on_unconditional_paths(model, num_classes, batch, seed, steps):
        change = out[1:] - out[1 + source]  # each class against the source (the source's own row is 0 / 0)
        ratios.append((change[:, :, :o].flatten(1).norm(dim=1) / change[:, :, -o:].flatten(1).norm(dim=1)).tolist())
    return ratios


@torch.no_grad()
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", help="model folder (default: the shipped default)")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--segments", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    loaded = load_pretrained(args.model)  # None: the shipped default
    model, normalizer, classes = loaded.model, loaded.normalizer, loaded.classes
    config = evaluate.CompareConfig(num_segments=args.segments)
    sampler = evaluate.make_sampler(model, normalizer, config)
    free = slice(1, args.segments - 2)  # seams between two free segments (the pinned ones have no dx)
    print(f"|e_k+1| / |b_k| on seams {list(range(args.segments))[free]} (1 = symmetric), and c_t E / C in J; "
          f"steps {PICKS}")
    for target in [c for c in classes if c != "everyday"]:
        guidance = RecordingGuidance(guidance_scale=config.guidance_scale, solver="exact", **DEFAULT_MDPA.as_dict())
        sampler.sample(source=torch.tensor(classes.index("everyday")), target=torch.tensor(classes.index(target)),
                       null=evaluate.null_condition(model), num_segments=args.segments, batch_size=args.batch,
                       feature_dim=model.config.nfeats, guidance=guidance, num_inference_steps=50, eta=1.0,
                       generator=torch.Generator().manual_seed(args.seed), progress=False)
        cells = [f"{' / '.join(f'{r:.2f}' for r in guidance.records[i][0][free].tolist())} "
                 f"({guidance.records[i][1]:.3f})" for i in PICKS]
        print(f"{target:>10}: " + "   ".join(cells))
    source = classes.index("everyday")
    control = window_halves_ratio(model, len(classes), source, args.batch * 4, args.seed)
    print(f"control, one window without stitching: |first o change| / |last o change|, steps {PICKS}")
    for c, target in enumerate(classes):
        if c != source:
            print(f"{target:>10}: " + "   ".join(f"{control[i][c]:.2f}" for i in PICKS))


if __name__ == "__main__":
    main()
