"""How far each class's conditional x0 prediction lies from the unconditional one, along the sampling path.

The control energy of a segment is ``c_t * s^2 * mean(((1 - w) (A - U) + w (B - U))^2)`` in x0 units (up to
the eps conversion), so when the source's gap ``|A - U|`` is smaller than the target's ``|B - U|`` the energy
pulls interior weights toward the source. This measures the gaps on the states of unconditional DDIM paths
(EDGE's sampler) of the given model, per class and step.

    python benchmarks/diagnostics/guidance_gap.py [--model DIR] [--batch 32] [--seed 0] [--json out.json]
"""

from __future__ import annotations

import argparse
import json

import torch

from dpa_edge import edge_scheduler
from dpa_edge.generation.sampler import NULL_CLASS, make_model_fn
from dpa_edge.model.pretrained import DEFAULT_MODEL_DIR, load_pretrained


@torch.no_grad()
def class_predictions_on_unconditional_paths(model, num_classes: int, batch: int, seed: int, steps: int = 50):
    """Yield ``(t, out)`` at every step of `batch` unconditional DDIM paths (EDGE's sampler, eta 1).

    ``out`` is (C + 1, batch, L, F): the null condition's x0 prediction, then every class's, on the same state.
    """
    model_fn, scheduler = make_model_fn(model), edge_scheduler()
    scheduler.set_timesteps(steps)
    generator = torch.Generator().manual_seed(seed)
    shape = (batch, model.config.seq_len, model.config.nfeats)
    x = torch.randn(shape, generator=generator)
    cond = torch.cat((torch.full((batch,), NULL_CLASS), torch.arange(num_classes).repeat_interleave(batch)))
    for t in scheduler.timesteps:
        out = model_fn(x.repeat(num_classes + 1, 1, 1), t.expand(len(cond)), cond).unflatten(0, (-1, batch))
        yield t, out
        noise = torch.randn(shape, generator=generator)
        x = scheduler.step(out[0], t, x, eta=1.0, use_clipped_model_output=True, variance_noise=noise).prev_sample


def guidance_gaps(model_dir: str, batch: int, seed: int, steps: int = 50) -> dict:
    """Mean ``(x0_c - x0_null)^2`` per class at every step of unconditional paths, and each over the first class."""
    pretrained = load_pretrained(model_dir)
    model, classes = pretrained.model, pretrained.classes
    gaps = {name: [] for name in classes}
    timesteps = []
    for t, out in class_predictions_on_unconditional_paths(model, len(classes), batch, seed, steps):
        timesteps.append(int(t))
        for c, name in enumerate(classes):
            gaps[name].append(float((out[c + 1] - out[0]).square().mean()))
    source = classes[0]
    ratio = {name: [g / s for g, s in zip(gaps[name], gaps[source])] for name in classes}
    return {"model": model_dir, "classes": list(classes), "timesteps": timesteps, "gaps": gaps,
            "ratio_to_source": ratio, "batch": batch, "seed": seed}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", default=str(DEFAULT_MODEL_DIR))
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json")
    args = parser.parse_args()
    result = guidance_gaps(args.model, args.batch, args.seed)
    picks = [0, 10, 25, 40, 49]
    print("mean (x0_c - x0_null)^2 on unconditional paths; columns: step " + ", ".join(map(str, picks)))
    for name in result["classes"]:
        gaps, ratio = result["gaps"][name], result["ratio_to_source"][name]
        print(f"{name:>10}: " + "  ".join(f"{gaps[i]:.2e} (x{ratio[i]:.1f})" for i in picks))
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(result, handle, indent=1)


if __name__ == "__main__":
    main()
