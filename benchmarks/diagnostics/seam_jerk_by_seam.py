"""Which seams carry a schedule's peak jerk: FlowMDM's PJ per seam against the weight gap across it.

One question: is a steep schedule's higher PJ under crossfade made at the seams where neighbouring weights differ
most (the pace of the transition), or at every seam (the stitching)? `dpa-motion transition`'s settings (K = 6),
everyday to each other class, seeds in one batch of 4 (`benchmarks/seams.py`'s generation):

    python benchmarks/diagnostics/seam_jerk_by_seam.py --methods sigmoid linear sine mdpa
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from seams import SOURCE, generate  # noqa: E402

from dpa_edge.cli import load_motion_model  # noqa: E402
from dpa_edge.evaluation.protocol import jerk_curve, peak_jerk, seam_frames  # noqa: E402
from dpa_edge.generation.methods import make_guidance  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--methods", nargs="+", default=["sigmoid", "linear", "sine", "mdpa"])
    parser.add_argument("--seeds", type=int, default=4)
    args = parser.parse_args(argv)
    motion_model = load_motion_model(None)
    L, K = motion_model.model.config.seq_len, 6
    seams = seam_frames(K, L, L // 2)
    targets = [c for c in motion_model.classes if c != SOURCE]
    for method in args.methods:
        joints = np.concatenate([generate(motion_model, method, "crossfade", "cosine", t, args.seeds, K, 50)
                                 for t in targets])
        per_seam = [peak_jerk(jerk_curve(joints, [b])) for b in seams]
        guidance = make_guidance(method)
        gaps = (np.diff(guidance.weights(K).numpy()).round(2).tolist() if hasattr(guidance, "weights")
                else "optimised per step")
        overall = peak_jerk(jerk_curve(joints, seams))
        print(f"{method:>8}: PJ per seam {[round(p, 4) for p in per_seam]}, all seams {overall:.4f}; "
              f"weight gaps between segments {gaps}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
