"""Golden regression: a fixed seed's 10-step sample of the shipped model with each guidance equals saved numbers.

In the style of diffusers' full-loop tests: a refactor that changes any output fails here. After a change that is
meant to change outputs, regenerate the numbers (and say why in the commit):

    .venv/bin/python tests/test_golden.py --write
"""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from dpa_edge.cli import METHODS, generate_transition, load_motion_model

GOLDEN = Path(__file__).parent / "data" / "golden.json"
CASES = [(method, "crossfade") for method in METHODS] + [("mdpa", "copy"), ("sine", "average")]


def summary(method: str, stitching: str, compiled: bool = False) -> dict:
    """Numbers that pin the whole output: sums, a strided sample of the features, the last step's weights.

    `compiled`: the model compiled (tests/test_edge_compile.py: within float rounding of the saved numbers)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        t = generate_transition(load_motion_model(None), "everyday", "dance", method, num_segments=3,
                                num_inference_steps=10, seed=0, progress=False, stitching=stitching,
                                compiled=compiled)
    finally:
        torch.set_num_threads(threads)
    features = t.motion.features.to(torch.float64).numpy()
    return {"sum": float(features.sum()), "abs_sum": float(np.abs(features).sum()),
            "sample": features.reshape(-1)[::97].tolist(), "weights": t.weights[-1].to(torch.float64).tolist(),
            "energy_sum": float(t.result.energy.sum())}


@pytest.mark.parametrize("method,stitching", CASES)
def test_outputs_equal_the_saved_ones(method, stitching):
    saved = json.loads(GOLDEN.read_text())[f"{method}/{stitching}"]
    now = summary(method, stitching)
    for key in ("sum", "abs_sum", "energy_sum"):
        assert now[key] == pytest.approx(saved[key], rel=1e-4, abs=1e-4), key
    np.testing.assert_allclose(now["sample"], saved["sample"], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(now["weights"], saved["weights"], rtol=1e-5, atol=1e-5)


if __name__ == "__main__" and "--write" in sys.argv:
    GOLDEN.write_text(json.dumps({f"{m}/{s}": summary(m, s) for m, s in CASES}, indent=1) + "\n")
    print(f"wrote {GOLDEN}")
