"""Why compiling the shipped model gains little on a CPU: the share of one eager call spent in matrix products.

``torch.compile`` fuses the elementwise work (layer norms, FiLM, GELU, softmax, the copies of transposes) but calls
the same BLAS / oneDNN kernels for the matrix products (``addmm``, ``bmm``), so their share of an eager call bounds
what it can gain: 1 / (1 - share of the rest) if the rest vanished. This profiles ``--repeats`` calls of the
shipped model at ``--items`` passes (`bench_edge_model.call_inputs`: a third each source, target and null) with
torch's profiler and prints that share and the top operators by self time.

    python benchmarks/diagnostics/call_profile.py [--items 119] [--threads 1] [--repeats 10]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/, for bench_edge_model

from bench_edge_model import call_inputs  # noqa: E402

from dpa_edge.cli import load_motion_model  # noqa: E402

MATMULS = ("aten::addmm", "aten::mm", "aten::bmm", "aten::baddbmm")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--items", type=int, default=119, help="segment passes in the call (default %(default)s)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default %(default)s)")
    parser.add_argument("--repeats", type=int, default=10, help="profiled calls (default %(default)s)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    model = load_motion_model(None).model
    x, t, cond, keep = call_inputs(model, args.items)
    with torch.no_grad():
        for _ in range(3):
            model(x, t, cond, keep_mask=keep)
        with torch.profiler.profile() as profile:
            for _ in range(args.repeats):
                model(x, t, cond, keep_mask=keep)
    events = profile.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    products = sum(e.self_cpu_time_total for e in events if e.key in MATMULS)
    share = products / total
    print(f"{args.items} items, {args.threads} thread(s): {total / 1e3 / args.repeats:.1f} ms a call (profiled); "
          f"matrix products {100 * share:.1f} %, the rest {100 * (1 - share):.1f} %: at most "
          f"{1 / share:.2f}x if the rest took no time")
    for event in sorted(events, key=lambda e: -e.self_cpu_time_total)[:8]:
        print(f"  {event.key:<28} {100 * event.self_cpu_time_total / total:5.1f} %  {event.count // args.repeats} "
              "calls a model call")


if __name__ == "__main__":
    main()
