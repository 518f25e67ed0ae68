"""The shipped model compiled (`dpa_edge.model.compile.compile_model`) against eager, and bfloat16 autocast's error.

Three measurements, each in its own process (the compiled code is specialised to the thread count it was built
for, so one process per ``--threads``):

- ``calls``: one model call at the sampler's shapes (``--items``: 119 passes, a chunk of the evaluation's
  64-sequence calls of 832 passes cut at `dpa_edge.generation.sampler.CPU_MODEL_CALL_SEGMENTS`; 88, a chunk of
  ``dpa-motion transition --segments 59``'s 175), compiled against eager, the two interleaved ``--repeats`` times
  (the machine may be shared: medians and ranges), and the largest difference of their outputs. The first
  compiled call's time is the compilation (torch's inductor cache makes a second process's first call shorter).
- ``pipeline``: ``pipe.model = torch.compile(pipe.model)``, the diffusers way, against the eager model in the same
  pipeline: one transition's sampling (`MotionTransitionOutput`'s sampler wall time, ``--segments``, 50 steps)
  after one warm-up call each, interleaved.
- ``bf16``: bfloat16 autocast's effect on the outputs where it is emulated (this runs on any CPU, slowly: its speed
  here says nothing of a CPU with AMX): one call's largest error relative to the float32 output's largest value,
  and the golden case (everyday -> dance, 3 segments, 10 steps, seed 0) sampled both ways; first, the time of one
  2048 x 512 by 512 x 1024 product in float32 and in bfloat16 (the emulation's cost where it is emulated).

    python benchmarks/bench_compile.py calls [--threads 1] [--items 119,88] [--repeats 10]
    python benchmarks/bench_compile.py pipeline [--threads 1] [--segments 6] [--repeats 3]
    python benchmarks/bench_compile.py bf16
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time
from collections.abc import Callable

import torch
from bench_edge_model import call_inputs

from dpa_edge.cli import generate_transition, load_motion_model
from dpa_edge.generation.sampler import make_model_fn
from dpa_edge.model.compile import compile_model
from dpa_edge.pipeline import MotionTransitionPipeline


def spread(times: list[float], scale: float = 1e3) -> str:
    """``median (min-max)``, in milliseconds by default."""
    return f"{statistics.median(times) * scale:.1f} ({min(times) * scale:.1f}-{max(times) * scale:.1f})"


def interleaved(runs: dict[str, Callable[[], object]], repeats: int) -> dict[str, list[float]]:
    """Seconds of each run, `repeats` times, in alternating order (A B, B A, ...)."""
    times: dict[str, list[float]] = {name: [] for name in runs}
    names = list(runs)
    for r in range(repeats):
        for name in names if r % 2 == 0 else names[::-1]:
            start = time.perf_counter()
            runs[name]()
            times[name].append(time.perf_counter() - start)
    return times


def bench_calls(items: list[int], repeats: int) -> None:
    """Compiled against eager, one call per size."""
    model = load_motion_model(None).model
    compiled = compile_model(model)
    with torch.no_grad():
        for size in items:
            x, t, cond, keep = call_inputs(model, size)
            start = time.perf_counter()
            out_compiled = compiled(x, t, cond, keep_mask=keep)
            first = time.perf_counter() - start
            out_eager = model(x, t, cond, keep_mask=keep)
            difference = float((out_compiled - out_eager).abs().max())
            times = interleaved({"eager": functools.partial(model, x, t, cond, keep_mask=keep),
                                 "compiled": functools.partial(compiled, x, t, cond, keep_mask=keep)}, repeats)
            ratio = statistics.median(times["eager"]) / statistics.median(times["compiled"])
            print(f"items {size}: first compiled call {first:.1f} s; eager {spread(times['eager'])} ms, compiled "
                  f"{spread(times['compiled'])} ms: {ratio:.2f}x; max |compiled - eager| {difference:.2e}",
                  flush=True)  # fmt: skip


def bench_pipeline(segments: int, repeats: int) -> None:
    """A transition's sampling, ``pipe.model = torch.compile(pipe.model)`` against the eager model."""
    pipe = MotionTransitionPipeline.from_pretrained()
    pipe.set_progress_bar_config(disable=True)
    eager = pipe.model
    compiled = torch.compile(eager, dynamic=True)
    seconds: dict[str, list[float]] = {"eager": [], "compiled": []}

    def sample(model: torch.nn.Module, name: str) -> torch.Tensor:
        pipe.model = model
        out = pipe("everyday", "dance", num_segments=segments, generator=torch.Generator().manual_seed(0))
        seconds[name].append(out.transition.wall_time)
        return out.joints

    start = time.perf_counter()
    joints_compiled = sample(compiled, "compiled")
    print(f"warm-up, compiled: {time.perf_counter() - start:.1f} s", flush=True)
    joints_eager = sample(eager, "eager")
    for times in seconds.values():
        times.clear()
    interleaved({"eager": lambda: sample(eager, "eager"), "compiled": lambda: sample(compiled, "compiled")}, repeats)
    ratio = statistics.median(seconds["eager"]) / statistics.median(seconds["compiled"])
    print(f"{segments} segments, 50 steps, sampling: eager {spread(seconds['eager'], 1)} s, compiled "
          f"{spread(seconds['compiled'], 1)} s: {ratio:.2f}x; max |joints compiled - eager| "
          f"{float((joints_compiled - joints_eager).abs().max()):.2e} m")  # fmt: skip


def bench_bf16() -> None:
    """bfloat16 autocast's error where it is emulated: one call, and the golden case's motion; a product's time."""
    a, b = torch.randn(2048, 512), torch.randn(512, 1024)
    for dtype in (torch.float32, torch.bfloat16):
        x, y = a.to(dtype), b.to(dtype)
        x @ y  # warm-up
        start = time.perf_counter()
        x @ y
        print(f"a 2048 x 512 by 512 x 1024 product in {dtype}: {time.perf_counter() - start:.3f} s")
    motion_model = load_motion_model(None)
    model = motion_model.model
    x, t, cond, keep = call_inputs(model, 30)
    cond = torch.where(keep, cond, -1)
    with torch.no_grad():
        full = make_model_fn(model)(x, t, cond)
        start = time.perf_counter()
        half = make_model_fn(model, torch.bfloat16)(x, t, cond)
        emulated = time.perf_counter() - start
    relative = float((half - full).abs().max() / full.abs().max())
    print(f"one call of 30 items: max |bf16 - fp32| / max |fp32| = {relative:.4f} ({emulated:.2f} s, emulated)")
    runs = {}
    for name, dtype in (("float32", None), ("bfloat16", torch.bfloat16)):
        start = time.perf_counter()
        runs[name] = generate_transition(motion_model, "everyday", "dance", "mdpa", num_segments=3,
                                         num_inference_steps=10, seed=0, progress=False, dtype=dtype)
        print(f"golden case, {name}: {time.perf_counter() - start:.1f} s")
    joints = {name: run.motion.joints for name, run in runs.items()}
    weights = {name: run.weights[-1] for name, run in runs.items()}
    error = float((joints["bfloat16"] - joints["float32"]).abs().max())
    spread_m = float(joints["float32"].abs().max())
    print(f"golden case: max |joints bf16 - fp32| = {error:.4f} m (largest |joint coordinate| {spread_m:.2f} m); "
          f"last-step weights fp32 {[round(float(w), 4) for w in weights['float32']]}, "
          f"bf16 {[round(float(w), 4) for w in weights['bfloat16']]}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("what", choices=("calls", "pipeline", "bf16"))
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    parser.add_argument("--items", default="119,88", help="call sizes, comma-separated (default %(default)s)")
    parser.add_argument("--repeats", type=int, default=10, help="interleaved repeats (default %(default)s)")
    parser.add_argument("--segments", type=int, default=6, help="pipeline: segments (default %(default)s)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} thread(s), CPU capability "
          f"{torch.backends.cpu.get_cpu_capability()}", flush=True)
    if args.what == "calls":
        bench_calls([int(v) for v in args.items.split(",")], args.repeats)
    elif args.what == "pipeline":
        bench_pipeline(args.segments, args.repeats)
    else:
        bench_bf16()


if __name__ == "__main__":
    main()
