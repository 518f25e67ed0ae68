"""Why `bench_sampler.py` at 2 threads misses its targets: the share outside the model, the model's own ratio.

All three parts run `bench_sampler.py`'s transformer (1.9 M parameters; B 4, K 6, L 60, overlap 30, 20 DDIM steps) and
its two-pass reference, sine schedule and M-DPA (exact).

1. **Feature width.** The same runs with frames of ``--channels`` (default 139, the benchmark's, and 8). The sampler
   issues the same operations at every width; at 8 channels its passes over the (B, K, L, D) tensors are 17 x
   smaller, so what is left is the cost of issuing them (Python, dispatch, the small host arithmetic). Prints each
   method's time outside the model per step, the share of the run it is, and the model's time per step (fastest of
   ``--repeats`` interleaved runs).
2. **The first operation after a model call.** The wall time of one tiny torch operation (an add on 4 numbers)
   right after every model call, then of the same operation at once again; and the same after the null model
   (``tanh(x)``, which evicts nothing). The difference is what the model's call costs the work that follows it:
   its caches, emptied by the model's weights and activations.
3. **Page faults in the model's calls**, the reason its own time over two-pass sampling's exceeds the call-count
   bound (3K - 2) / (2K): the minor page faults per step inside the model and outside it, and the model's time per
   step, for two-pass sampling (48 sequences a call) and M-DPA (64), under glibc's default allocator and then with
   freed memory kept for reuse (``mallopt``: mmap and trim thresholds of 1 GiB, as the environment variables
   ``MALLOC_MMAP_THRESHOLD_=1073741824 MALLOC_TRIM_THRESHOLD_=1073741824`` set them for a whole process). Skipped
   where the C library has no ``mallopt``.

    python benchmarks/diagnostics/outside_share.py [--threads 2] [--repeats 5] [--channels 139,8]
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import resource
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: bench_sampler
from bench_sampler import SEGMENTS, TWO_PASS, NullDenoiser, TimedModel, TinyDenoiser, make_runners  # noqa: E402

METHODS = (TWO_PASS, "sine", "M-DPA exact")
STEPS = 20


def outside_by_width(channels: int, repeats: int) -> dict[str, tuple[float, float, float]]:
    """``{method: (outside ms per step, outside share, model ms per step)}`` of the fastest of ``repeats`` runs."""
    torch.manual_seed(0)
    model_fn = TimedModel(TinyDenoiser(channels=channels).eval())
    runners = make_runners(model_fn, channels=channels)
    for name in METHODS:  # warm-up
        runners[name](2, 0)
    runs: dict[str, list[tuple[float, float]]] = {name: [] for name in METHODS}
    for r in range(repeats):
        for name in METHODS[r % len(METHODS):] + METHODS[: r % len(METHODS)]:
            model_fn.seconds = 0.0
            start = time.perf_counter()
            runners[name](STEPS, r)
            runs[name].append((time.perf_counter() - start, model_fn.seconds))
    out = {}
    for name, results in runs.items():
        wall, inside = min(results)
        out[name] = (1e3 * (wall - inside) / STEPS, (wall - inside) / wall, 1e3 * inside / STEPS)
    return out


class ProbedModel(TimedModel):
    """A timed model after whose every call one tiny operation is timed twice (outside the model's time)."""

    def __init__(self, model: torch.nn.Module) -> None:
        super().__init__(model)
        self.tiny = torch.zeros(4, dtype=torch.float64)
        self.first: list[float] = []
        self.again: list[float] = []

    def __call__(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = super().__call__(x, t, cond)
        for times in (self.first, self.again):
            start = time.perf_counter()
            self.tiny.add(1.0)
            times.append(time.perf_counter() - start)
        return out


def first_operation(model: torch.nn.Module) -> tuple[float, float]:
    """Median microseconds of the tiny operation right after a model call, and again, over an M-DPA run."""
    torch.manual_seed(0)
    model_fn = ProbedModel(model.eval())
    run = make_runners(model_fn)["M-DPA exact"]
    run(2, 0)
    model_fn.first.clear()
    model_fn.again.clear()
    run(STEPS, 0)
    return 1e6 * statistics.median(model_fn.first), 1e6 * statistics.median(model_fn.again)


M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters
KEEP = 1 << 30


class FaultCountingModel(TimedModel):
    """A timed model that also counts the process's minor page faults during its calls."""

    def __init__(self, model: torch.nn.Module) -> None:
        super().__init__(model)
        self.faults = 0

    def __call__(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        before = _minor_faults()
        out = super().__call__(x, t, cond)
        self.faults += _minor_faults() - before
        return out


def _minor_faults() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def page_faults(repeats: int) -> dict[str, tuple[float, float, float]]:
    """``{method: (faults per step inside the model, outside it, model ms per step)}``: two-pass and M-DPA."""
    torch.manual_seed(0)
    model_fn = FaultCountingModel(TinyDenoiser().eval())
    runners = make_runners(model_fn)
    methods = (TWO_PASS, "M-DPA exact")
    for name in methods:
        runners[name](2, 0)
    runs: dict[str, list[tuple[float, int, int]]] = {name: [] for name in methods}
    for r in range(repeats):
        for name in methods:
            model_fn.seconds, model_fn.faults = 0.0, 0
            before = _minor_faults()
            runners[name](STEPS, r)
            runs[name].append((model_fn.seconds, model_fn.faults, _minor_faults() - before - model_fn.faults))
    return {name: (statistics.median(f for _, f, _ in results) / STEPS,
                   statistics.median(o for _, _, o in results) / STEPS,
                   1e3 * min(s for s, _, _ in results) / STEPS) for name, results in runs.items()}


def _keep_freed_memory() -> bool:
    """glibc's ``mallopt``: serve and keep allocations up to 1 GiB on the heap; False where there is none."""
    name = ctypes.util.find_library("c")
    libc = ctypes.CDLL(name) if name else None
    if libc is None or not hasattr(libc, "mallopt"):
        return False
    return bool(libc.mallopt(M_MMAP_THRESHOLD, KEEP)) and bool(libc.mallopt(M_TRIM_THRESHOLD, KEEP))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--channels", default="139,8", help="comma-separated feature widths (default 139,8)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    widths = [int(c) for c in args.channels.split(",")]
    if any(c < 7 for c in widths):
        parser.error("--channels: every width must be >= 7 (the root channels are 4, 5, 6)")
    print(f"{torch.get_num_threads()} threads, {STEPS} DDIM steps, fastest of {args.repeats} interleaved runs")
    print("1. time outside the model per step by feature width (the same operations; passes 139 / D x smaller)")
    print(f"  {'D':>4s} {'method':16s} {'outside ms/step':>15s} {'share':>7s} {'model ms/step':>13s}")
    for channels in widths:
        for name, (outside, share, inside) in outside_by_width(channels, args.repeats).items():
            print(f"  {channels:4d} {name:16s} {outside:15.3f} {100 * share:6.2f}% {inside:13.2f}")
    print("2. one tiny torch op (add on 4 numbers) after every model call of an M-DPA run, median us")
    for label, model in (("transformer", TinyDenoiser()), ("null (tanh)", NullDenoiser())):
        first, again = first_operation(model)
        print(f"  after the {label:12s} first {first:7.1f}   again {again:7.1f}")
    bound = (3 * SEGMENTS - 2) / (2 * SEGMENTS)
    print(f"3. minor page faults per step (median of {args.repeats} runs) and model ms per step (fastest); model-call "
          f"bound of M-DPA / two-pass {bound:.4f}")
    for allocator in ("glibc default", "memory kept"):
        if allocator == "memory kept" and not _keep_freed_memory():
            print("  memory kept: skipped (no mallopt in this C library)")
            break
        faults = page_faults(args.repeats)
        ratio = faults["M-DPA exact"][2] / faults[TWO_PASS][2]
        for name, (inside, outside, model_ms) in faults.items():
            print(f"  {allocator:13s} {name:16s} inside the model {inside:8.0f}  outside {outside:6.0f}  "
                  f"model {model_ms:6.2f} ms/step")
        print(f"  {allocator:13s} model time M-DPA / two-pass {ratio:.4f}")


if __name__ == "__main__":
    main()
