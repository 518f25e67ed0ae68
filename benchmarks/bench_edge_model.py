"""Wall time of one call of the shipped EDGE motion model at the batch shapes long-range sampling gives it.

A sampler's step calls the model once with every segment's passes: B sequences x K segments x 3 (the source, the
target and the null condition), all at one timestep, so a call holds three distinct conditions whatever its size.
This times that call (fastest and median of ``--repeats``, after a warm-up) at ``--items`` sizes, and checks the
outputs are finite; ``--bf16`` also times the call under CPU bfloat16 autocast and prints its largest error relative
to the float32 output's largest value. ``--chunks`` times each call split as the sampler splits it under
``max_batch_size`` (the fewest chunks of at most that many items, of equal sizes), interleaved: the choice of
`sampler.CPU_MODEL_CALL_SEGMENTS`; ``--edge-sizes`` times a class model of EDGE's sizes instead (width
512, 150 frames, 8 layers, 139 features, 7 classes; random weights, seed 0). Run it against another checkout of the
repository by putting that checkout first on the path:

    python benchmarks/bench_edge_model.py [--threads 1] [--repeats 20] [--items 30,255,600] [--bf16]
    python benchmarks/bench_edge_model.py --items 221,444 --chunks 32,64,128,160,444 [--repeats 8]
    python benchmarks/bench_edge_model.py --edge-sizes --items 40 --chunks 2,5,10,20,40 --repeats 3
    PYTHONPATH=OTHER:OTHER/adapters python benchmarks/bench_edge_model.py   # the same, another version's model
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch import Tensor

from dpa_edge.cli import load_motion_model
from dpa_edge.model.network import DanceDecoder
from dpa_guidance.sampling import chunk_cuts


def call_inputs(model: torch.nn.Module, items: int) -> tuple[torch.Tensor, ...]:
    """``(x, t, cond, keep)`` of one call: a third each source (class 0), target (class 1) and null, t = 500."""
    generator = torch.Generator().manual_seed(0)
    x = torch.randn(items, model.config.seq_len, model.config.nfeats, generator=generator)
    third = torch.arange(items) % 3
    return x, torch.full((items,), 500), torch.where(third == 0, 0, 1), third != 2


def time_call(model: torch.nn.Module, items: int, repeats: int, bf16: bool = False) -> tuple[float, float, Tensor]:
    """Fastest and median seconds of one forward over `items` items, and its output (float32)."""
    x, t, cond, keep = call_inputs(model, items)
    times = []
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        out = model(x, t, cond, keep_mask=keep).float()
        if not torch.isfinite(out).all():
            raise RuntimeError("the model returned non-finite values")
        for _ in range(repeats):
            start = time.perf_counter()
            model(x, t, cond, keep_mask=keep)
            times.append(time.perf_counter() - start)
    return min(times), statistics.median(times), out


def time_chunks(model: torch.nn.Module, items: int, chunks: list[int], repeats: int) -> dict[int, list[float]]:
    """Seconds of one call of `items` split into the fewest chunks of at most c items (equal sizes), for each c."""
    x, t, cond, keep = call_inputs(model, items)
    times: dict[int, list[float]] = {c: [] for c in chunks}
    with torch.no_grad():
        model(x, t, cond, keep_mask=keep)
        for r in range(repeats):
            for c in chunks if r % 2 else chunks[::-1]:  # interleaved, alternating the order
                cuts = chunk_cuts(items, c)
                start = time.perf_counter()
                for a, b in zip(cuts, cuts[1:]):
                    model(x[a:b], t[a:b], cond[a:b], keep_mask=keep[a:b])
                times[c].append(time.perf_counter() - start)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    parser.add_argument("--repeats", type=int, default=20, help="timed calls per size (default 20)")
    parser.add_argument("--items", default="30,255,600", help="comma-separated call sizes (default 30,255,600)")
    parser.add_argument("--bf16", action="store_true", help="also time CPU bfloat16 autocast and its error")
    parser.add_argument("--chunks", default=None, metavar="C,C,...",
                        help="time each call split into chunks of at most C items (the sampler's max_batch_size)")
    parser.add_argument("--edge-sizes", action="store_true",
                        help="a class model of EDGE's sizes with random weights instead of the shipped model")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.edge_sizes:
        torch.manual_seed(0)
        model = DanceDecoder(nfeats=139, num_classes=7, cond_feature_dim=None, dropout=0.0).eval()
    else:
        model = load_motion_model(None).model.eval()
    sizes = [int(v) for v in args.items.split(",")]
    name = "EDGE-sized model (random weights)" if args.edge_sizes else "shipped model"
    print(f"{name} ({sum(p.numel() for p in model.parameters()) / 1e6:.2f} M parameters, "
          f"{model.config.seq_len} frames), {args.threads} thread(s), fastest (median) of {args.repeats}")
    if args.chunks:
        chunks = [int(v) for v in args.chunks.split(",")]
        print(f"{'items':>6} {'chunk <=':>8} {'ms/call':>16} {'ms/item':>9}")
        for items in sizes:
            for c, times in time_chunks(model, items, chunks, args.repeats).items():
                print(f"{items:>6} {c:>8} {min(times) * 1e3:>8.1f} ({statistics.median(times) * 1e3:>6.1f}) "
                      f"{min(times) * 1e3 / items:>9.3f}")
        return
    print(f"{'items':>6} {'ms/call':>16} {'ms/item':>9}" + (f" {'bf16 ms/call':>18} {'rel. error':>10}" if args.bf16
                                                          else ""))
    for items in sizes:
        fastest, median, out = time_call(model, items, args.repeats)
        line = f"{items:>6} {fastest * 1e3:>8.1f} ({median * 1e3:>6.1f}) {fastest * 1e3 / items:>9.3f}"
        if args.bf16:
            low, low_median, low_out = time_call(model, items, args.repeats, bf16=True)
            error = float((low_out - out).abs().max() / out.abs().max())
            line += f" {low * 1e3:>9.1f} ({low_median * 1e3:>6.1f}) {error:>10.4f}"
        print(line)


if __name__ == "__main__":
    main()
