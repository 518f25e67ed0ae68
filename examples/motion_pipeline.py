"""An everyday-to-dance transition with `dpa_edge.MotionTransitionPipeline`, the diffusers way, saved as ``.npz``.

Run: ``python examples/motion_pipeline.py`` (the shipped model, 4 segments, 20 steps; a few seconds on a CPU).
"""

from pathlib import Path

import torch

from dpa_edge import MotionTransitionPipeline
from dpa_edge.io.export import write_motion


def main(model=None, segments=4, steps=20, out="example_output", seed=0):
    pipe = MotionTransitionPipeline.from_pretrained(model)  # None: the shipped default; or a model folder
    pipe.set_progress_bar_config(disable=True)
    print("classes:", ", ".join(pipe.classes))
    source, target = ("everyday", "dance") if {"everyday", "dance"} <= set(pipe.classes) else pipe.classes[:2]
    output = pipe(source, target, num_segments=segments, num_inference_steps=steps,
                  generator=torch.Generator().manual_seed(seed))  # M-DPA, the same as `dpa-motion transition --seed`
    print("joints", tuple(output.joints.shape), "(frames, joints, xyz)")
    print("weights", tuple(output.weights.shape), "(steps, segments); final:",
          [round(w, 2) for w in output.weights[-1].tolist()])
    print("energy per step", tuple(output.energy.shape), "features", tuple(output.motion.features.shape))
    path = write_motion(Path(out) / "pipeline_transition.npz", output.motion, output.transition.records())
    print("wrote", path)
    return path


if __name__ == "__main__":
    main()
