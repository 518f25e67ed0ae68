"""Streaming against whole-sequence sampling: throughput, first-segment latency and peak memory as K grows.

`LongRangeSampler.stream` denoises windows of W segments and commits C of them per window (the last window all
it holds), so each committed segment costs about W / C segments' denoising where one `sample` call over all K
segments costs one. Setup: the transformer of `bench_sampler.py` (``--model tiny``, default: 1.9 M parameters,
L = 60 frames, overlap 30, 139 channels) or the analytic `GaussianClassModel` (``--model gaussian``: 3 classes,
L = 30, overlap 15, 16 channels; nearly free, so it shows the sampler's own cost per window); DDIM, 10 steps,
eta 1, M-DPA (exact solver), batch 1; the segments are dropped as they come, as a consumer writing them out
would. Times: the runs of one table interleaved in one process, ``--repeats`` rounds, the fastest and the median
(a shared CPU's noise only ever adds); peak RSS: each configuration once more in a fresh process.

``--mode table`` (default): for K = 16, 64, 256, the whole sequence (`sample`) and the stream at the sampler's
default window and commit (or ``--window``, ``--commit``): time, throughput over the whole sequence's, the time
to the first segment over one window's sampling time (a `sample` of W segments), peak RSS.

``--mode commits``: at K = 64 (``--segments``) and W (``--window``, default 4), every commit C = 1 .. W - 1:
throughput over the whole sequence's, the first segment's latency, the look-ahead W - C (the segments after it
that a committed segment was denoised with). ``--mode windows``: the same for W = 3, 4, 6, 8 at the default
commit.

    python benchmarks/bench_streaming.py [--mode table|commits|windows] [--model tiny|gaussian] [--window W]
        [--commit C] [--threads 2] [--repeats 3] [--clock wall|cpu]
"""

from __future__ import annotations

import argparse
import inspect
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch
from diffusers import DDIMScheduler

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_sampler import TinyDenoiser  # noqa: E402

from dpa_guidance import ControlEnergyGuidance, LongRangeSampler  # noqa: E402
from dpa_guidance.sampling import default_commit  # noqa: E402
from dpa_guidance.testing import NULL_CLASS, GaussianClassModel  # noqa: E402

STEPS = 10
SEGMENTS = (16, 64, 256)
WINDOWS = (3, 4, 6, 8)
MODELS = {"tiny": (60, 30, 139), "gaussian": (30, 15, 16)}  # L, overlap, channels
DEFAULT_WINDOW = inspect.signature(LongRangeSampler.stream).parameters["window_segments"].default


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


def run_once(sampler: LongRangeSampler, model: str, config: tuple, seed: int, clock) -> tuple[float, float]:
    """(time, time to the first segment) of one run; ``config`` is ("sample", K) or ("stream", K, W, C or None)."""
    kind, num_segments = config[:2]
    start = clock()
    if kind == "sample":  # the whole sequence in one call: its first segment comes with the last
        sampler.sample(**conditions(model, num_segments, seed))
        total = clock() - start
        return total, total
    window, commit = config[2:]
    extra = {} if commit is None else {"commit_segments": commit}
    first = None
    for _ in sampler.stream(window_segments=window, **extra, **conditions(model, num_segments, seed)):
        first = clock() - start if first is None else first  # the segments are dropped as they come
    return clock() - start, first


def timings(args: argparse.Namespace, configs: list[tuple]) -> dict:
    """Every config ``--repeats`` times, interleaved (starting one later each round): fastest and median."""
    clock = time.process_time if args.clock == "cpu" else time.perf_counter
    sampler = make_sampler(args.model)
    run_once(sampler, args.model, ("stream", 4, 2, 1), 0, clock)  # warm-up
    runs = {config: [] for config in configs}
    for r in range(args.repeats):
        for config in configs[r % len(configs):] + configs[: r % len(configs)]:
            runs[config].append(run_once(sampler, args.model, config, r, clock))
    out = {}
    for config, values in runs.items():
        best = min(values)
        out[config] = {"fastest": best[0], "first": best[1], "median": statistics.median(v[0] for v in values)}
    return out


def peak_mb() -> float:
    """This process's peak resident set, MB (Linux /proc VmHWM: unlike ``ru_maxrss``, not inherited from a parent)."""
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmHWM:")) / 1024


def peak_rss(args: argparse.Namespace, config: tuple) -> float:
    """Peak RSS (MB) of a fresh process running ``config`` once."""
    command = [sys.executable, __file__, "--model", args.model, "--threads", str(args.threads), "--peak",
               json.dumps(list(config))]
    return json.loads(subprocess.run(command, check=True, capture_output=True, text=True).stdout)["peak_mb"]


def table(args: argparse.Namespace) -> None:
    W = args.window or DEFAULT_WINDOW
    C = args.commit if args.commit is not None else default_commit(W)
    configs = [("sample", W)] + [c for K in SEGMENTS for c in (("sample", K), ("stream", K, W, C))]
    times = timings(args, configs)
    window = times[("sample", W)]
    print(f"window W={W}, commit C={C}; one window (a sample of {W} segments): fastest {window['fastest']:.3f} s")
    header = (f"{'method':<7} {'K':>4} {'fastest s':>10} {'median s':>9} {'x whole':>8} {'median':>7} "
              f"{'first segment s':>16} {'x window':>9} {'peak RSS MB':>12}")
    print(header)
    print("-" * len(header))
    for K in SEGMENTS:
        whole = times[("sample", K)]
        for config in (("sample", K), ("stream", K, W, C)):
            row = times[config]
            print(f"{config[0]:<7} {K:>4} {row['fastest']:>10.2f} {row['median']:>9.2f} "
                  f"{whole['fastest'] / row['fastest']:>8.3f} {whole['median'] / row['median']:>7.3f} "
                  f"{row['first']:>16.3f} {row['first'] / window['fastest']:>9.2f} {peak_rss(args, config):>12.0f}")


def sweep(args: argparse.Namespace, streams: list[tuple], label) -> None:
    K = args.segments
    windows = sorted({config[2] for config in streams})
    times = timings(args, [("sample", K)] + [("sample", W) for W in windows] + streams)
    whole = times[("sample", K)]
    print(f"K={K}: whole sequence fastest {whole['fastest']:.2f} s, median {whole['median']:.2f} s")
    header = (f"{'window':>6} {'commit':>6} {'look-ahead':>10} {'fastest s':>10} {'x whole':>8} {'median':>7} "
              f"{'first segment s':>16} {'x window':>9}")
    print(header)
    print("-" * len(header))
    for config in streams:
        W, C = config[2], label(config)
        row, window = times[config], times[("sample", W)]
        print(f"{W:>6} {C:>6} {W - C:>10} {row['fastest']:>10.2f} {whole['fastest'] / row['fastest']:>8.3f} "
              f"{whole['median'] / row['median']:>7.3f} {row['first']:>16.3f} {row['first'] / window['fastest']:>9.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", choices=("table", "commits", "windows"), default="table")
    parser.add_argument("--model", choices=tuple(MODELS), default="tiny")
    parser.add_argument("--window", type=int, default=None, help="default: the sampler's")
    parser.add_argument("--commit", type=int, default=None, help="default: the sampler's")
    parser.add_argument("--segments", type=int, default=64, help="--mode commits, windows: K (default %(default)s)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3, help="interleaved rounds (default %(default)s)")
    parser.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                        help="wall time (default) or the process's CPU time (use with --threads 1 on a shared CPU)")
    parser.add_argument("--peak", help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.peak:
        run_once(make_sampler(args.model), args.model, tuple(json.loads(args.peak)), 0, time.perf_counter)
        print(json.dumps({"peak_mb": peak_mb()}))
        return
    L, overlap, channels = MODELS[args.model]
    print(f"{args.model} model, L={L}, overlap {overlap}, {channels} channels, {STEPS} DDIM steps, eta 1, batch 1, "
          f"M-DPA exact; {args.threads} thread(s), {args.clock} time, {args.repeats} interleaved rounds")
    if args.mode == "table":
        table(args)
    elif args.mode == "commits":
        W = args.window or DEFAULT_WINDOW
        sweep(args, [("stream", args.segments, W, C) for C in range(1, W)], lambda config: config[3])
    else:
        sweep(args, [("stream", args.segments, W, None) for W in WINDOWS], lambda config: default_commit(config[2]))


if __name__ == "__main__":
    main()
