"""Wall time of long-range sampling with the exact solver, the paper's Adam and a fixed sine schedule.

Setup of issue 2: a 4-layer transformer of about 1.9 M parameters (width 192), batch 4, K = 6 segments
of 60 frames, 139 channels, 20 DDIM steps. Methods are run interleaved, `--repeats` times each, and
compared by their median. Also times the solver alone (box QP on prebuilt K x K systems, B=64, K=16) and
the construction of the system (inner products over B, K, L, D).

    python benchmarks/bench_sampler.py [--repeats 5] [--threads 2]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from diffusers import DDIMScheduler
from torch import nn

from dpa_guidance import ControlEnergyGuidance, LongRangeSampler, MixingProblem, ScheduleGuidance
from dpa_guidance.solvers import box_qp


class TinyDenoiser(nn.Module):
    """A class-conditional transformer denoiser: id -1 is the learned null class."""

    def __init__(self, channels=139, width=192, layers=4, heads=4, num_classes=4, length=60):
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

    def __init__(self, model):
        self.model, self.seconds = model, 0.0

    def __call__(self, x, t, cond):
        start = time.perf_counter()
        out = self.model(x, t, cond)
        self.seconds += time.perf_counter() - start
        return out


def time_sampling(sampler, guidance, steps, batch, segments, seed=0) -> tuple[float, float]:
    """Wall time of one ``sample()`` call and the part of it spent outside the model."""
    sampler.model_fn.seconds = 0.0
    start = time.perf_counter()
    sampler.sample(torch.tensor(0), torch.tensor(1), torch.tensor(-1), num_segments=segments, batch_size=batch,
                   feature_dim=139, guidance=guidance, num_inference_steps=steps,
                   generator=torch.Generator().manual_seed(seed), progress=False)
    total = time.perf_counter() - start
    return total, total - sampler.model_fn.seconds


def bench_sampling(repeats: int) -> None:
    torch.manual_seed(0)
    model = TinyDenoiser().eval()
    params = sum(p.numel() for p in model.parameters())
    scheduler = DDIMScheduler(beta_schedule="squaredcos_cap_v2", prediction_type="sample")
    sampler = LongRangeSampler(TimedModel(model), scheduler, segment_length=60, overlap=30, root_channels=(4, 5, 6))
    methods = {
        "sine (fixed)": ScheduleGuidance("sine"),
        "exact": ControlEnergyGuidance(solver="exact"),
        "adam (20 steps)": ControlEnergyGuidance(solver="adam"),
    }
    time_sampling(sampler, methods["exact"], 2, 4, 6)  # warm-up
    times = {name: [] for name in methods}
    outside = {name: [] for name in methods}
    for r in range(repeats):
        for name, guidance in methods.items():
            total, rest = time_sampling(sampler, guidance, 20, 4, 6, seed=r)
            times[name].append(total)
            outside[name].append(rest)
    base = statistics.median(times["sine (fixed)"])
    model_time = statistics.median(t - o for name in methods for t, o in zip(times[name], outside[name]))
    base_rest = statistics.median(outside["sine (fixed)"])
    print(f"model: {params / 1e6:.2f} M parameters; batch 4, K=6, L=60, D=139, 20 DDIM steps, "
          f"{torch.get_num_threads()} threads, median of {repeats}; model calls {model_time:.3f} s per run")
    print("  wall ratio = median wall time / sine's; overhead ratio = (model time + the method's time outside")
    print("  the model) / (model time + sine's), which the noise of a shared CPU in the model call does not blur")
    for name, ts in times.items():
        med, rest = statistics.median(ts), statistics.median(outside[name])
        print(f"  {name:16s} wall {med:7.3f} s (ratio {med / base:.4f})   outside model {rest:6.3f} s   "
              f"overhead ratio {(model_time + rest) / (model_time + base_rest):.4f}")


def bench_solver(B=64, K=16, repeats=200) -> None:
    g = torch.Generator().manual_seed(0)
    L, D = 60, 139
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
          f"{1e3 * statistics.median(build):.2f} ms")
    small = []
    for _ in range(50):
        problem = MixingProblem(*(t[:4, :6] for t in (x, U, A, T)), 0.5, overlap=30, root_channels=(4, 5, 6))
        start = time.perf_counter()
        problem.quadratic()
        small.append(time.perf_counter() - start)
    print(f"system build (B=4, K=6, L={L}, D={D}): median {1e3 * statistics.median(small):.3f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    bench_solver()
    bench_sampling(args.repeats)


if __name__ == "__main__":
    main()
