"""The I/O wing: safe readers of user files, motion exports (npz, pkl, bvh, glTF), video rendering and the viewer."""
