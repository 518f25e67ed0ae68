"""Streaming against whole-sequence sampling: throughput, first-segment latency and peak memory as K grows.

`LongRangeSampler.stream` denoises windows of W segments and commits C of them per window (the last window all
it holds), so each committed segment costs about W / C segments' denoising where one `sample` call over all K
segments costs one. Setup: the transformer of `bench_sampler.py` (``--model tiny``, default: 1.9 M parameters,
L = 60 frames, overlap 30, 139 channels) or the analytic `GaussianClassModel` (``--model gaussian``: 3 classes,
L = 30, overlap 15, 16 channels; nearly free, so it shows the sampler's own cost per window); DDIM, 10 steps,
eta 1, M-DPA (exact solver), batch 1. Every measurement runs in a fresh process (peak RSS is per process); the
segments are dropped as they come, as a consumer writing them out would.

``--mode table`` (default): for K = 16, 64, 256, the whole sequence (`sample`) and the stream at the sampler's
default commit (or ``--commit``): wall time, throughput (segments per second) over the whole sequence's, the
time to the first segment against one window's sampling time (a `sample` of W segments), and peak RSS.

``--mode commits``: at K = 64 (``--segments``), every commit C = 1 .. W - 1: throughput over the whole
sequence's, the first segment's latency and the look-ahead W - C (segments a committed segment was denoised
with beyond itself). ``--mode windows``: the same for W = 3, 4, 6, 8 at the default commit.

    python benchmarks/bench_streaming.py [--mode table|commits|windows] [--model tiny|gaussian] [--window 4]
        [--commit C] [--threads 2] [--repeats 1] [--clock wall|cpu]
"""

from __future__ import annotations

import argparse
import inspect
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import torch
from diffusers import DDIMScheduler

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_sampler import TinyDenoiser  # noqa: E402

from dpa_guidance import ControlEnergyGuidance, LongRangeSampler  # noqa: E402
from dpa_guidance.testing import NULL_CLASS, GaussianClassModel  # noqa: E402

STEPS = 10
SEGMENTS = (16, 64, 256)
WINDOWS = (3, 4, 6, 8)
MODELS = {"tiny": (60, 30, 139), "gaussian": (30, 15, 16)}  # L, overlap, channels


def default_commit(window: int) -> int | None:
    """The commit `LongRangeSampler.stream` takes when none is given (None: it has no default for W)."""
    default = inspect.signature(LongRangeSampler.stream).parameters["commit_segments"].default
    return window - 1 if default is None else default


def make_sampler(model: str) -> LongRangeSampler:
    scheduler = DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="sample", clip_sample=False)
    L, overlap, channels = MODELS[model]
    if model == "tiny":
        torch.manual_seed(0)
        net = TinyDenoiser(channels=channels, length=L).eval()
        denoiser = lambda x, t, cond: net(x, t, cond)  # noqa: E731
    else:
        means = torch.linspace(-1.0, 1.0, 3)[:, None] * torch.linspace(0.5, 1.0, channels)[None, :]
        denoiser = GaussianClassModel(means, L, alphas_cumprod=scheduler.alphas_cumprod)
    return LongRangeSampler(denoiser, scheduler, segment_length=L, overlap=overlap)


def conditions(model: str, num_segments: int, seed: int) -> dict:
    target = 1 if model == "tiny" else 2
    return dict(source=torch.tensor(0), target=torch.tensor(target), null=torch.tensor(NULL_CLASS),
                num_segments=num_segments, feature_dim=MODELS[model][2], guidance=ControlEnergyGuidance(),
                num_inference_steps=STEPS, eta=1.0, generator=torch.Generator().manual_seed(seed), progress=False)


def _rss_mb() -> float:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * resource.getpagesize() / 2**20


def measure(model: str, kind: str, num_segments: int, window: int, commit: int | None, repeats: int,
            clock=time.perf_counter) -> dict:
    """One measurement in this process: fastest time, its first segment's latency, peak RSS (MB)."""
    sampler = make_sampler(model)
    before = _rss_mb()
    best = None
    for r in range(repeats):
        start = clock()
        first = None
        if kind == "stream":
            extra = {} if commit is None else {"commit_segments": commit}
            for _ in sampler.stream(window_segments=window, **extra, **conditions(model, num_segments, r)):
                first = clock() - start if first is None else first  # segments dropped as they come
        else:  # "sample": the whole sequence in one call; its first segment comes with the last
            sampler.sample(**conditions(model, num_segments, r))
        wall = clock() - start
        if best is None or wall < best["wall"]:
            best = {"wall": wall, "first": wall if first is None else first}
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KB on Linux
    return {**best, "peak_mb": peak, "added_mb": peak - before}


def run_fresh(args: argparse.Namespace, kind: str, num_segments: int, commit: int | None = None) -> dict:
    command = [sys.executable, __file__, "--run", kind, "--segments", str(num_segments), "--model", args.model,
               "--window", str(args.window), "--threads", str(args.threads), "--repeats", str(args.repeats),
               "--clock", args.clock]
    if commit is not None:
        command += ["--commit", str(commit)]
    return json.loads(subprocess.run(command, check=True, capture_output=True, text=True).stdout)


def table(args: argparse.Namespace) -> None:
    W, C = args.window, args.commit if args.commit is not None else default_commit(args.window)
    window = run_fresh(args, "sample", W)
    print(f"one window ({W} segments, one sample call): {window['wall']:.3f} s")
    header = (f"{'method':<8} {'K':>4} {'wall s':>8} {'segments/s':>11} {'x whole':>8} {'first segment s':>16} "
              f"{'x window':>9} {'peak RSS MB':>12} {'added MB':>9}")
    print(header)
    print("-" * len(header))
    for num_segments in SEGMENTS:
        whole = run_fresh(args, "sample", num_segments)
        streamed = run_fresh(args, "stream", num_segments, C)
        for name, row in (("sample", whole), ("stream", streamed)):
            print(f"{name:<8} {num_segments:>4} {row['wall']:>8.2f} {num_segments / row['wall']:>11.2f} "
                  f"{whole['wall'] / row['wall']:>8.3f} {row['first']:>16.3f} {row['first'] / window['wall']:>9.2f} "
                  f"{row['peak_mb']:>12.0f} {row['added_mb']:>9.0f}")


def commits(args: argparse.Namespace) -> None:
    K, W = args.segments, args.window
    whole = run_fresh(args, "sample", K)
    window = run_fresh(args, "sample", W)
    print(f"K={K}: whole sequence {whole['wall']:.2f} s; one window ({W} segments) {window['wall']:.3f} s")
    header = f"{'commit':>6} {'look-ahead':>10} {'wall s':>8} {'x whole':>8} {'first segment s':>16} {'x window':>9}"
    print(header)
    print("-" * len(header))
    for C in range(1, W):
        row = run_fresh(args, "stream", K, C)
        print(f"{C:>6} {W - C:>10} {row['wall']:>8.2f} {whole['wall'] / row['wall']:>8.3f} {row['first']:>16.3f} "
              f"{row['first'] / window['wall']:>9.2f}")


def windows(args: argparse.Namespace) -> None:
    K = args.segments
    whole = run_fresh(args, "sample", K)
    print(f"K={K}: whole sequence {whole['wall']:.2f} s; every window with the default commit (W - 1)")
    header = (f"{'window':>6} {'commit':>6} {'wall s':>8} {'x whole':>8} {'first segment s':>16} {'one window s':>13} "
              f"{'x window':>9} {'peak RSS MB':>12}")
    print(header)
    print("-" * len(header))
    for W in WINDOWS:
        args.window = W
        window = run_fresh(args, "sample", W)
        row = run_fresh(args, "stream", K)
        print(f"{W:>6} {default_commit(W):>6} {row['wall']:>8.2f} {whole['wall'] / row['wall']:>8.3f} "
              f"{row['first']:>16.3f} {window['wall']:>13.3f} {row['first'] / window['wall']:>9.2f} "
              f"{row['peak_mb']:>12.0f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", choices=("table", "commits", "windows"), default="table")
    parser.add_argument("--model", choices=tuple(MODELS), default="tiny")
    parser.add_argument("--window", type=int, default=4)
    parser.add_argument("--commit", type=int, default=None, help="default: the sampler's")
    parser.add_argument("--segments", type=int, default=64, help="--mode commits: K (default %(default)s)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=1, help="fastest of this many runs per measurement")
    parser.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                        help="wall time (default) or the process's CPU time (use with --threads 1 on a shared CPU)")
    parser.add_argument("--run", choices=("stream", "sample"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.run:
        clock = time.process_time if args.clock == "cpu" else time.perf_counter
        print(json.dumps(measure(args.model, args.run, args.segments, args.window, args.commit, args.repeats, clock)))
        return
    print(f"{args.model} model, L={MODELS[args.model][0]}, overlap {MODELS[args.model][1]}, {MODELS[args.model][2]} "
          f"channels, {STEPS} DDIM steps, eta 1, batch 1, M-DPA exact; window {args.window}; {args.threads} "
          f"thread(s), {args.clock} time, fastest of {args.repeats}, each measurement a fresh process")
    {"table": table, "commits": commits, "windows": windows}[args.mode](args)


if __name__ == "__main__":
    main()
