"""Training throughput (optimizer steps/s and windows/s) of `dpa_edge.training.train` on this machine.

Runs the real training step (forward, EDGE loss with FK, backward, clipping, Adan, EMA) of each candidate
size on synthetic normalised windows (throughput does not depend on the values), `--seconds` each after
`--warmup` steps, with `--threads` torch threads.

    python benchmarks/bench_training.py [--seconds 30] [--threads 2] [--candidates default]
    python benchmarks/bench_training.py --candidates 4x128x64 4x192x128   # layers x width x batch
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import torch

from dpa_edge.model.representation import MinMaxNormalizer
from dpa_edge.training.train import PRESETS, TrainConfig, TrainData, _build_run, _one_step

NFEATS, NUM_CLASSES, NUM_WINDOWS = 139, 7, 2048


def candidate(spec: str) -> TrainConfig:
    """A preset name, or ``LAYERSxWIDTHxBATCH`` on the default preset (heads 4, ff 2x width)."""
    if spec in PRESETS:
        return PRESETS[spec]
    layers, width, batch = (int(v) for v in spec.split("x"))
    return replace(PRESETS["default"], num_layers=layers, latent_dim=width, ff_size=2 * width, batch_size=batch)


def synthetic_data(config: TrainConfig, seed: int = 0) -> TrainData:
    generator = torch.Generator().manual_seed(seed)
    features = torch.rand(NUM_WINDOWS, config.window, NFEATS, generator=generator) * 2 - 1
    labels = torch.randint(0, NUM_CLASSES, (NUM_WINDOWS,), generator=generator)
    classes = tuple(f"class{i}" for i in range(NUM_CLASSES))
    return TrainData(features, labels, MinMaxNormalizer.fit(features), classes)


def measure(config: TrainConfig, seconds: float, warmup: int) -> dict:
    config = replace(config, num_classes=NUM_CLASSES, checkpoint_every=10**9)
    run = _build_run(config, synthetic_data(config), Path("."), None)
    for _ in range(warmup):
        _one_step(run)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        _one_step(run)
        steps += 1
    elapsed = time.perf_counter() - start
    parameters = sum(p.numel() for p in run.ema.parameters())
    return {
        "layers": config.num_layers, "latent_dim": config.latent_dim, "ff_size": config.ff_size,
        "heads": config.num_heads, "batch_size": config.batch_size, "window": config.window,
        "optimizer": config.optimizer, "parameters": parameters, "steps": steps,
        "steps_per_s": round(steps / elapsed, 3), "samples_per_s": round(steps * config.batch_size / elapsed, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--candidates", nargs="+", default=["default"])
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", help="also write the results to this JSON file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    results = []
    print(f"torch {torch.__version__}, {args.threads} threads, {args.seconds:g} s per candidate")
    for spec in args.candidates:
        result = measure(candidate(spec), args.seconds, args.warmup)
        results.append({"candidate": spec, **result})
        print(f"{spec:>12}: {result['parameters'] / 1e6:.2f} M params, batch {result['batch_size']}, "
              f"{result['steps_per_s']:.2f} steps/s, {result['samples_per_s']:.0f} windows/s")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
