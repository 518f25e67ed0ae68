"""One everyday-to-dance transition with M-DPA from the shipped model, saved for Blender, NumPy and as a GIF."""

from pathlib import Path

from dpa_edge.cli import generate_transition, load_motion_model, write_transition

motion_model = load_motion_model()  # the shipped default; load_motion_model("path/to/model_dir") for your own
print("classes:", ", ".join(motion_model.classes))
transition = generate_transition(motion_model, source="everyday", target="dance", method="mdpa",
                                 num_segments=6, num_inference_steps=50, seed=0)
out = Path("example_output")
for name in ("transition.bvh", "transition.npz", "transition.pkl", "transition.gif"):
    print("wrote", write_transition(out / name, transition))
final = transition.result.weights[-1, 0]  # mixing weight per segment at the last denoising step
print("final weights per segment:", [round(w, 2) for w in final.tolist()])
print(f"{transition.motion.num_frames} frames at {transition.motion.fps} fps, sampled in {transition.wall_time:.1f} s")
