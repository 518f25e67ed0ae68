"""Streaming cost per segment: `LongRangeSampler.stream` against one `sample` call over all segments.

Setup: the analytic `GaussianClassModel` (3 classes, L = 30 frames, 16 channels, overlap 15), DDIM, 10 steps,
eta 1, M-DPA (exact solver), batch 1. For K = 8, 16, 32 segments it reports the wall time per segment, the time
to the first segment, the wall time per window (per `sample` call), the largest model batch (segments per call)
and the largest tensor the model is given (elements), the median of `--repeats` runs. `stream` keeps a window
of W segments (default 4, one committed per window; the last window commits its W), so its cost per window and
its tensors should not depend on K; `sample` holds all K at once.

    python benchmarks/bench_streaming.py [--repeats 3] [--threads 1] [--window 4] [--commit 1]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from diffusers import DDIMScheduler

from dpa_guidance import ControlEnergyGuidance, LongRangeSampler
from dpa_guidance.testing import NULL_CLASS, GaussianClassModel

L, OVERLAP, CHANNELS, STEPS = 30, 15, 16, 10
SEGMENTS = (8, 16, 32)


class MeteredModel:
    """Wraps the denoiser and records the largest batch (segments) and input tensor (elements) it is given."""

    def __init__(self, model):
        self.model, self.calls, self.largest_batch, self.largest_tensor = model, 0, 0, 0

    def __call__(self, x, t, cond):
        self.calls += 1
        self.largest_batch = max(self.largest_batch, x.shape[0])
        self.largest_tensor = max(self.largest_tensor, x.numel())
        return self.model(x, t, cond)


def make_sampler() -> LongRangeSampler:
    """The benchmark's sampler around a fresh metered analytic model."""
    scheduler = DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="sample", clip_sample=False)
    means = torch.linspace(-1.0, 1.0, 3)[:, None] * torch.linspace(0.5, 1.0, CHANNELS)[None, :]
    model = GaussianClassModel(means, L, alphas_cumprod=scheduler.alphas_cumprod)
    return LongRangeSampler(MeteredModel(model), scheduler, segment_length=L, overlap=OVERLAP)


def conditions(num_segments: int) -> dict:
    """Source class 0 to target class 2, plus the sampling settings shared by both methods."""
    return dict(source=torch.tensor(0), target=torch.tensor(2), null=torch.tensor(NULL_CLASS),
                num_segments=num_segments, feature_dim=CHANNELS, guidance=ControlEnergyGuidance(),
                num_inference_steps=STEPS, eta=1.0, generator=torch.Generator().manual_seed(0), progress=False)


def time_stream(num_segments: int, window: int, commit: int) -> tuple[float, float, float, int, int]:
    """(s per segment, s to the first segment, s per window, largest batch, largest tensor) of one stream."""
    sampler = make_sampler()
    start = time.perf_counter()
    first, count = None, 0
    for _ in sampler.stream(window_segments=window, commit_segments=commit, **conditions(num_segments)):
        first = time.perf_counter() - start if first is None else first
        count += 1  # the segments are dropped: a consumer writes them out as they come
    total = time.perf_counter() - start
    meter = sampler.model_fn
    windows = meter.calls // STEPS  # one model call per step and window
    return total / count, first, total / windows, meter.largest_batch, meter.largest_tensor


def time_sample(num_segments: int) -> tuple[float, float, float, int, int]:
    """The same five numbers for one `sample` call (one window; its first segment comes with the last)."""
    sampler = make_sampler()
    start = time.perf_counter()
    sampler.sample(**conditions(num_segments))
    total = time.perf_counter() - start
    return total / num_segments, total, total, sampler.model_fn.largest_batch, sampler.model_fn.largest_tensor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--window", type=int, default=4)
    parser.add_argument("--commit", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"GaussianClassModel, L={L}, overlap={OVERLAP}, {CHANNELS} channels, {STEPS} DDIM steps, batch 1, "
          f"M-DPA exact; stream window {args.window}, commit {args.commit}; {args.threads} thread(s), "
          f"median of {args.repeats}")
    header = (f"{'method':<8} {'K':>3} {'ms/segment':>11} {'first segment s':>16} {'ms/window':>10} "
              f"{'max batch':>10} {'max tensor':>11}")
    print(header)
    print("-" * len(header))
    for name, run in (("stream", lambda k: time_stream(k, args.window, args.commit)), ("sample", time_sample)):
        for num_segments in SEGMENTS:
            runs = [run(num_segments) for _ in range(args.repeats)]
            per_segment, first, per_window = (statistics.median(r[i] for r in runs) for i in range(3))
            batch, tensor = runs[0][3:]
            print(f"{name:<8} {num_segments:>3} {1000 * per_segment:>11.1f} {first:>16.3f} {1000 * per_window:>10.1f} "
                  f"{batch:>10} {tensor:>11}")


if __name__ == "__main__":
    main()
