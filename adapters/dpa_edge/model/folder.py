"""A model folder's layout, in one place: its file names and where the shipped models live.

A model folder (what training exports to ``OUT/model``, what ``--model DIR`` reads) holds the EMA weights
(`WEIGHTS_FILE` + `CONFIG_FILE`, diffusers' layout), the normaliser (`NORMALIZER_FILE`), the class names in id
order (`CLASSES_FILE`), the training record (`TRAINING_FILE`: the `TrainConfig` and the run's facts) and, once
``dpa-motion calibrate`` has run, `CALIBRATION_FILE`.
"""

from pathlib import Path

__all__ = ["CALIBRATION_FILE", "CLASSES_FILE", "CONFIG_FILE", "DEFAULT_MODEL_DIR", "MODEL_FILES", "NORMALIZER_FILE",
           "PRETRAINED_DIR", "TRAINING_FILE", "WEIGHTS_FILE"]

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "diffusion_pytorch_model.safetensors"
NORMALIZER_FILE = "normalizer.safetensors"
CLASSES_FILE = "classes.json"
TRAINING_FILE = "training.json"
CALIBRATION_FILE = "calibration.json"
MODEL_FILES = (CONFIG_FILE, WEIGHTS_FILE, NORMALIZER_FILE, CLASSES_FILE, TRAINING_FILE)
"""The files every model folder has."""

PRETRAINED_DIR = Path(__file__).parents[1] / "pretrained"
"""The shipped models: ``default`` (the motion model) and the evaluation's classifiers."""
DEFAULT_MODEL_DIR = PRETRAINED_DIR / "default"
