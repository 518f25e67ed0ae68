"""Wall time of long-range sampling: every guidance against EDGE-style two-pass sampling; the solver; scaling in K.

Setup of issue 2 (and 18): a 4-layer transformer of about 1.9 M parameters (width 192), batch 4, K = 6 segments
of 60 frames overlapping by 30, 139 channels, 20 DDIM steps.

``--mode sampling`` (default) times, interleaved, ``--repeats`` runs of every guidance and of the two-pass
reference: EDGE-style long sampling written here with plain torch over the same scheduler (one condition, the
conditional and the unconditional pass of every segment in one model call of 2 B K sequences, the prediction and
the state hard-copied onto the next segment's head, ``x_k+1[:o] <- x_k[L-o:]``). M-DPA needs 3 K - 2 segment
passes per step where two-pass sampling needs 2 K (the pinned first and last segments need two predictions, the
others three), so the model calls alone bound M-DPA / two-pass at (3K - 2) / (2K). It prints the fastest and the
median time of each method, the fraction of it spent outside the model (the sampler's own work, the scheduler's
step included), each guidance's time over two-pass sampling beside that bound, and the same ratio of the time
inside the model (what the model calls themselves cost on this CPU). It also times the solver alone (box QP on
prebuilt K x K systems, B = 64, K = 16) and the construction of the system. ``--clock cpu`` measures the
process's CPU time instead of wall time: with ``--threads 1`` it does not count the waits of a shared CPU.

``--model null`` replaces the transformer by ``tanh(x)``, a model that costs next to nothing: the fastest times are
then the sampler's own work with its data and code still in the caches (what the same work costs after a real
model's call, which evicts them, is the real model's "outside" time).

``--mode scaling`` samples the whole sequence with M-DPA (exact) for K = 2 .. 64 at batch 1 and 8, each in a
fresh process, and prints the time and the peak memory it adds (peak RSS over the RSS before sampling), per
segment too, and the time outside the model per segment and step: all should stay flat in K. On a CPU the model's
own time per sequence grows with the batch it is given (its activations leave the caches); ``--max-batch N``
splits its calls into chunks of N sequences (`LongRangeSampler`'s ``max_batch_size``).

    python benchmarks/bench_sampler.py [--repeats 5] [--threads 2] [--clock wall|cpu] [--model transformer|null]
    python benchmarks/bench_sampler.py --mode scaling [--steps 4] [--threads 2] [--clock wall|cpu] [--max-batch N]
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

import torch
from diffusers import DDIMScheduler
from torch import nn

from dpa_guidance import ControlEnergyGuidance, LongRangeSampler, MixingProblem, ScheduleGuidance
from dpa_guidance.solvers import box_qp

LENGTH, OVERLAP, CHANNELS = 60, 30, 139
BATCH, SEGMENTS, STEPS = 4, 6, 20
SCALING_SEGMENTS, SCALING_BATCHES = (2, 4, 8, 16, 32, 64), (1, 8)
TWO_PASS = "two-pass (EDGE)"
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
clock = time.perf_counter  # --clock cpu: the process's CPU time (with --threads 1, blind to a shared CPU's waits)


class TinyDenoiser(nn.Module):
    """A class-conditional transformer denoiser: id -1 is the learned null class."""

    def __init__(self, channels=CHANNELS, width=192, layers=4, heads=4, num_classes=4, length=LENGTH):
        super().__init__()
        self.inp = nn.Linear(channels, width)
        self.pos = nn.Parameter(torch.zeros(1, length, width))
        self.time = nn.Sequential(nn.Linear(1, width), nn.SiLU(), nn.Linear(width, width))
        self.cls = nn.Embedding(num_classes + 1, width)
        layer = nn.TransformerEncoderLayer(width, heads, 4 * width, dropout=0.0, batch_first=True, norm_first=True)
        self.body = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.out = nn.Linear(width, channels)
        self.num_classes = num_classes

    def forward(self, x, t, cond):
        cls = torch.where(cond < 0, torch.full_like(cond, self.num_classes), cond)
        h = self.inp(x) + self.pos + (self.time(t.float()[:, None] / 1000) + self.cls(cls))[:, None]
        return torch.tanh(self.out(self.body(h)))


class TimedModel:
    """Wraps the denoiser and accumulates the wall time spent inside it."""

    def __init__(self, model: nn.Module) -> None:
        self.model, self.seconds = model, 0.0

    def __call__(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        start = clock()
        out = self.model(x, t, cond)
        self.seconds += clock() - start
        return out


def make_scheduler() -> DDIMScheduler:
    return DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="sample")


@torch.no_grad()
def two_pass_sample(model_fn, scheduler, cond: torch.Tensor, null: torch.Tensor, num_segments: int, batch: int,
                    steps: int, guidance_scale: float = 2.0, seed: int = 0, channels: int = CHANNELS) -> torch.Tensor:
    """EDGE-style long sampling in plain torch: one condition, two passes per segment, hard copy stitching.

    Every step is one model call on the conditional and the unconditional input of all B K segments, CFG with
    ``guidance_scale``, the prediction's and (after ``scheduler.step``) the state's overlaps copied from the
    previous segment's tail; the initial noise is stitched the same way.
    """
    L, o = LENGTH, OVERLAP
    x = torch.randn((batch, num_segments, L, channels), generator=torch.Generator().manual_seed(seed))
    x[:, 1:, :o] = x[:, :-1, L - o :]
    n = batch * num_segments
    conds = torch.cat([cond.expand(n), null.expand(n)])
    scheduler.set_timesteps(steps)
    for t in scheduler.timesteps:
        flat = x.reshape(n, L, channels)
        conditional, unconditional = model_fn(torch.cat([flat, flat]), t.expand(2 * n), conds).chunk(2)
        prediction = (unconditional + guidance_scale * (conditional - unconditional)).reshape(x.shape)
        prediction[:, 1:, :o] = prediction[:, :-1, L - o :]
        x = scheduler.step(prediction, t, x).prev_sample
        x[:, 1:, :o] = x[:, :-1, L - o :]
    return x


def make_runners(model_fn: TimedModel, channels: int = CHANNELS) -> dict:
    """Every method as a callable ``run(steps, seed)`` on frames of ``channels``: two-pass, then each guidance."""
    sampler = LongRangeSampler(model_fn, make_scheduler(), segment_length=LENGTH, overlap=OVERLAP,
                               root_channels=(4, 5, 6))
    reference_scheduler = make_scheduler()
    guidances = {
        "linear": ScheduleGuidance("linear"),
        "sigmoid": ScheduleGuidance("sigmoid"),
        "sine": ScheduleGuidance("sine"),
        "cosine": ScheduleGuidance("cosine"),
        "M-DPA exact": ControlEnergyGuidance(solver="exact"),
        "M-DPA exact, crossfade": ControlEnergyGuidance(solver="exact", stitching="crossfade"),
        "M-DPA adam (20 steps)": ControlEnergyGuidance(solver="adam"),
    }

    def guided(guidance):
        return lambda steps, seed: sampler.sample(
            torch.tensor(0), torch.tensor(1), torch.tensor(-1), num_segments=SEGMENTS, batch_size=BATCH,
            feature_dim=channels, guidance=guidance, num_inference_steps=steps,
            generator=torch.Generator().manual_seed(seed), progress=False)

    runners = {TWO_PASS: lambda steps, seed: two_pass_sample(model_fn, reference_scheduler, torch.tensor(1),
                                                             torch.tensor(-1), SEGMENTS, BATCH, steps, seed=seed,
                                                             channels=channels)}
    runners.update({name: guided(guidance) for name, guidance in guidances.items()})
    return runners


class NullDenoiser(nn.Module):
    """``tanh(x)``: a model that costs next to nothing, so that a run's time is the sampler's own (``--model null``)."""

    def forward(self, x, t, cond):
        return torch.tanh(x)


def bench_sampling(repeats: int, steps: int = STEPS, model_name: str = "transformer") -> None:
    torch.manual_seed(0)
    model = (TinyDenoiser() if model_name == "transformer" else NullDenoiser()).eval()
    params = sum(p.numel() for p in model.parameters())
    model_fn = TimedModel(model)
    runners = make_runners(model_fn)
    for run in runners.values():  # warm-up
        run(2, 0)
    wall = {name: [] for name in runners}
    inside = {name: [] for name in runners}
    names = list(runners)
    for r in range(repeats):
        for name in names[r % len(names):] + names[: r % len(names)]:  # alternate, starting one later each round
            model_fn.seconds = 0.0
            start = clock()
            runners[name](steps, r)
            wall[name].append(clock() - start)
            inside[name].append(model_fn.seconds)
    bound = (3 * SEGMENTS - 2) / (2 * SEGMENTS)
    print(f"model: {model_name}, {params / 1e6:.2f} M parameters; batch {BATCH}, K={SEGMENTS}, L={LENGTH}, "
          f"overlap {OVERLAP}, D={CHANNELS}, {steps} DDIM steps, {torch.get_num_threads()} threads, {repeats} "
          "interleaved runs each, "
          f"{'CPU' if clock is time.process_time else 'wall'} time")
    print(f"  ratio: over two-pass sampling (fastest / fastest, median / median); bound (3K-2)/(2K) = {bound:.4f}, "
          f"bound + 5 % = {1.05 * bound:.4f}")
    print("  outside: the share of a run's time spent outside the model, i.e. the sampler's own work with the")
    print("  scheduler's step (fastest run's; median over runs); model ratio: the time inside the model over")
    print("  two-pass sampling's (fastest; median), what the model calls alone cost against the bound; excess:")
    print("  ratio / model ratio (fastest), what the sampler's own work adds to it")
    header = (f"  {'method':24s} {'fastest s':>9s} {'median s':>9s} {'outside':>8s} {'median':>7s} "
              f"{'ratio':>7s} {'median':>7s} {'model ratio':>11s} {'median':>7s} {'excess':>7s}")
    print(header)
    fastest_ref, median_ref = min(wall[TWO_PASS]), statistics.median(wall[TWO_PASS])
    model_fastest_ref, model_median_ref = min(inside[TWO_PASS]), statistics.median(inside[TWO_PASS])
    for name in names:
        best = min(range(repeats), key=lambda i: wall[name][i])
        share = 1 - inside[name][best] / wall[name][best]
        median_share = statistics.median(1 - m / w for m, w in zip(inside[name], wall[name]))
        ratio, model_ratio = min(wall[name]) / fastest_ref, min(inside[name]) / model_fastest_ref
        ratios = (f"{ratio:7.4f} {statistics.median(wall[name]) / median_ref:7.4f} {model_ratio:11.4f} "
                  f"{statistics.median(inside[name]) / model_median_ref:7.4f} {ratio / model_ratio:7.4f}")
        print(f"  {name:24s} {min(wall[name]):9.3f} {statistics.median(wall[name]):9.3f} {100 * share:7.2f}% "
              f"{100 * median_share:6.2f}% {ratios}")


def bench_solver(B=64, K=16, repeats=200) -> None:
    g = torch.Generator().manual_seed(0)
    L, D = LENGTH, CHANNELS
    x, U, A, T = (torch.randn(B, K, L, D, generator=g) for _ in range(4))
    build = []
    for _ in range(20):
        problem = MixingProblem(x, U, A, T + 0.5, 0.5, overlap=30, root_channels=(4, 5, 6))
        start = time.perf_counter()
        Q, q, _ = problem.quadratic()  # the inner products are computed on first use, then cached
        build.append(time.perf_counter() - start)
    ramp = torch.linspace(0, 1, K, dtype=torch.float64).expand(B, K).contiguous()
    lower = (ramp - 0.2).clamp(0, 1)
    upper = (ramp + 0.2).clamp(0, 1)
    lower[:, [0, -1]] = upper[:, [0, -1]] = ramp[:, [0, -1]]
    for name, lo, hi in (("trust region 0.2", lower, upper), ("whole box", torch.zeros_like(ramp),
                                                                 torch.ones_like(ramp))):
        lo, hi = lo.clone(), hi.clone()
        lo[:, [0, -1]] = hi[:, [0, -1]] = ramp[:, [0, -1]]
        solve = []
        for _ in range(repeats):
            start = time.perf_counter()
            _, info = box_qp(Q, q, lo, hi, ramp)
            solve.append(time.perf_counter() - start)
        print(f"box QP B={B}, K={K} ({name}): median {1e3 * statistics.median(solve):.3f} ms, "
              f"fastest {1e3 * min(solve):.3f} ms, "
              f"iterations max {int(info['iterations'].max())}")
    print(f"system build (B={B}, K={K}, L={L}, D={D}, float32 contraction): median "
          f"{1e3 * statistics.median(build):.2f} ms, fastest {1e3 * min(build):.2f} ms")
    small = []
    for _ in range(50):
        problem = MixingProblem(*(t[:4, :6] for t in (x, U, A, T)), 0.5, overlap=30, root_channels=(4, 5, 6))
        start = time.perf_counter()
        problem.quadratic()
        small.append(time.perf_counter() - start)
    print(f"system build (B=4, K=6, L={L}, D={D}): median {1e3 * statistics.median(small):.3f} ms, "
          f"fastest {1e3 * min(small):.3f} ms")


def _rss_mb() -> float:
    """The process's resident set now, MB (Linux /proc)."""
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * resource.getpagesize() / 2**20


def scaling_one(num_segments: int, batch: int, steps: int, repeats: int, max_batch: int | None = None) -> dict:
    """One whole-sequence configuration in this process: fastest time and the peak RSS sampling added."""
    torch.manual_seed(0)
    model_fn = TimedModel(TinyDenoiser().eval())
    sampler = LongRangeSampler(model_fn, make_scheduler(), segment_length=LENGTH, overlap=OVERLAP,
                               root_channels=(4, 5, 6), max_batch_size=max_batch)
    kwargs = dict(num_segments=num_segments, batch_size=batch, feature_dim=CHANNELS, guidance=ControlEnergyGuidance(),
                  num_inference_steps=steps, progress=False)
    sampler.sample(torch.tensor(0), torch.tensor(1), torch.tensor(-1), **{**kwargs, "num_segments": 2,
                                                                          "num_inference_steps": 1})  # warm-up
    before = _rss_mb()
    walls, outside = [], []
    for r in range(repeats):
        model_fn.seconds = 0.0
        start = clock()
        sampler.sample(torch.tensor(0), torch.tensor(1), torch.tensor(-1), generator=torch.Generator().manual_seed(r),
                       **kwargs)
        walls.append(clock() - start)
        outside.append(walls[-1] - model_fn.seconds)
    with open("/proc/self/status") as status:  # VmHWM: this process's peak (ru_maxrss may carry a parent's)
        peak = next(int(line.split()[1]) for line in status if line.startswith("VmHWM:")) / 1024
    best = min(range(repeats), key=lambda i: walls[i])
    return {"wall": walls[best], "outside": outside[best], "peak_added_mb": peak - before}


def bench_scaling(steps: int, repeats: int, threads: int | None, clock_name: str, max_batch: int | None) -> None:
    chunks = f"model calls of at most {max_batch} sequences" if max_batch else "one model call per step"
    print(f"whole-sequence sampling, M-DPA exact, {steps} DDIM steps, L={LENGTH}, overlap {OVERLAP}, D={CHANNELS}, "
          f"{chunks}, {threads or torch.get_num_threads()} threads, {clock_name} time; each row a fresh process, "
          f"fastest of {repeats}")
    print("  outside: the time outside the model per segment and step (the sampler's own work and the scheduler's)")
    header = (f"  {'B':>2s} {'K':>3s} {'time s':>8s} {'ms/segment/step':>16s} {'outside ms':>11s} {'share':>7s} "
              f"{'peak added MB':>14s} {'MB/segment':>11s}")
    print(header)
    for batch in SCALING_BATCHES:
        for num_segments in SCALING_SEGMENTS:
            command = [sys.executable, __file__, "--mode", "scaling-one", "--segments", str(num_segments),
                       "--batch", str(batch), "--steps", str(steps), "--repeats", str(repeats), "--clock", clock_name]
            if threads:
                command += ["--threads", str(threads)]
            if max_batch:
                command += ["--max-batch", str(max_batch)]
            row = json.loads(subprocess.run(command, check=True, capture_output=True, text=True).stdout)
            per = 1e3 / (num_segments * steps)
            print(f"  {batch:2d} {num_segments:3d} {row['wall']:8.3f} {per * row['wall']:16.2f} "
                  f"{per * row['outside']:11.3f} {100 * row['outside'] / row['wall']:6.2f}% "
                  f"{row['peak_added_mb']:14.1f} {row['peak_added_mb'] / num_segments:11.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", choices=("sampling", "scaling", "scaling-one"), default="sampling")
    parser.add_argument("--repeats", type=int, default=None, help="default 5 (sampling), 1 (scaling)")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--clock", choices=tuple(CLOCKS), default="wall",
                        help="wall time (default) or the process's CPU time (use with --threads 1 on a shared CPU)")
    parser.add_argument("--steps", type=int, default=None, help=f"DDIM steps (default {STEPS}; --mode scaling: 4)")
    parser.add_argument("--max-batch", type=int, default=None, metavar="N",
                        help="--mode scaling: the sampler's max_batch_size (model calls of at most N sequences)")
    parser.add_argument("--model", choices=("transformer", "null"), default="transformer",
                        help="--mode sampling: the benchmark's transformer (default) or tanh(x), the sampler alone")
    parser.add_argument("--segments", type=int, default=SEGMENTS, help=argparse.SUPPRESS)
    parser.add_argument("--batch", type=int, default=1, help=argparse.SUPPRESS)
    args = parser.parse_args()
    global clock
    clock = CLOCKS[args.clock]
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.mode == "scaling-one":
        print(json.dumps(scaling_one(args.segments, args.batch, args.steps or 4, args.repeats or 1, args.max_batch)))
    elif args.mode == "scaling":
        bench_scaling(args.steps or 4, args.repeats or 1, args.threads, args.clock, args.max_batch)
    else:
        bench_solver()
        bench_sampling(args.repeats or 5, args.steps or STEPS, args.model)


if __name__ == "__main__":
    main()
