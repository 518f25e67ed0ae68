"""`MotionTransitionPipeline`: class-to-class motion transitions as a diffusers ``DiffusionPipeline``.

The pipeline runs the transition entry point (`dpa_edge.transition.sample_transition`, as ``dpa-motion
transition`` does): EDGE's own long-form sampler drives the model, stepped by the pipeline's scheduler, and only the
mixing weights differ between methods (`dpa_edge.generation.methods.METHODS`). Its registered
components are the ``model`` (a class-conditioned `DanceDecoder`), the ``scheduler`` (EDGE's DDIM,
`edge_scheduler`), and the model folder's ``normalizer``, ``classes``, ``train_config`` and
``metadata`` (`dpa_edge.model.pretrained`), so ``pipe.components``, ``from_pipe`` and ``MotionTransitionPipeline(
**pipe.components)`` hold everything.

``save_pretrained(DIR)`` writes diffusers' layout: ``DIR/model_index.json``, ``DIR/scheduler/`` and ``DIR/model/``,
the last a complete model folder of the project's layout (weights, ``config.json``, ``normalizer.safetensors``,
``classes.json``, ``training.json``), so ``DIR/model`` also loads with `dpa_edge.model.pretrained.load_pretrained` and
``dpa-motion --model``. `MotionTransitionPipeline.from_pretrained` reads such a folder, a model folder of the
project's layout, or (with no argument) the shipped default model.

Example::

    pipe = MotionTransitionPipeline.from_pretrained()
    out = pipe("everyday", "dance", num_segments=4, num_inference_steps=20,
               generator=torch.Generator().manual_seed(0))
    out.joints.shape  # (T, J, 3)
"""

from __future__ import annotations

import contextlib
import importlib
import json
import operator
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from diffusers import DiffusionPipeline, SchedulerMixin
from diffusers.utils import BaseOutput

from dpa_edge.generation.continuation import Clip
from dpa_edge.generation.preset import SamplingPreset, edge_scheduler
from dpa_edge.io.readers import read_text, reading
from dpa_edge.model.assembly import AssembledMotion
from dpa_edge.model.compile import check_motion_model
from dpa_edge.model.folder import CLASSES_FILE, TRAINING_FILE
from dpa_edge.model.network import DanceDecoder
from dpa_edge.model.pretrained import PretrainedModel
from dpa_edge.model.recipe import TrainConfig
from dpa_edge.model.representation import MinMaxNormalizer
from dpa_edge.transition import (
    DEFAULT_STEPS,
    MethodKnobs,
    Transition,
    UsageError,
    load_motion_model,
    sample_transition,
    sampling_preset,
)
from dpa_guidance.conversions import resolve_prediction_type
from dpa_guidance.guidance import TransitionGuidance

__all__ = ["OUTPUT_TYPES", "MotionTransitionOutput", "MotionTransitionPipeline"]

OUTPUT_TYPES = ("npz", "joints", "latent")
"""``"npz"``: the joints plus the assembled motion and the `Transition` record (what `dpa_edge.io.export` and
`dpa_edge.io.save.write_transition` save); ``"joints"``: the joint positions (and the per-step records) only;
``"latent"``: the sampler's final segments (K, L, F) in the model's normalised space first (diffusers'
``output_type="latent"``), with the joints and records."""

CALLBACK_TENSOR_INPUTS = ("latents", "denoised", "weights")
"""What ``callback_on_step_end`` can ask for: the state after the step (1, K, L, F), the step's x0 estimate (same
shape) and the mixing weights (1, K); a returned ``"latents"`` replaces the state."""

SAVE_OPTIONS = ("safe_serialization", "variant", "max_shard_size", "push_to_hub")
LOAD_OPTIONS = ("model", "scheduler", "normalizer", "classes", "train_config", "metadata", "torch_dtype", "dtype",
                "variant")
_PYTHON_NAMES = {"--segments": "`num_segments`", "--steps": "`num_inference_steps`", "--timeline": "`timeline`",
                 "--source": "`source`", "--target": "`target`", "--stream": "`window_segments`",
                 "--commit": "`commit_segments`", "--continue-from": "`continue_from`"}

ClassRef = str | int
"""A class by name, or by the model's class id."""


@dataclass
class MotionTransitionOutput(BaseOutput):
    """What `MotionTransitionPipeline` returns (``None`` fields are left out of the dict and of ``to_tuple()``).

    Attributes:
        latents: with ``output_type="latent"``: the final segments (K, L, F), normalised (else None).
        joints: (T, J, 3) joint positions of the whole motion (Z-up, metres).
        weights: (steps, K) every segment's mixing weight at every step (of the window that committed it, when
            streamed).
        timesteps: (steps,) the scheduler's timesteps.
        energy: (steps,) control energy per step; ``None`` for a streamed run (its records are per window).
        overlap_cost: (steps,) overlap cost per step; ``None`` when streamed.
        objective: (steps,) the objective per step; ``None`` when streamed.
        motion: with ``output_type="npz"``: the assembled motion (features, rotations, root, joints, fps).
        transition: with ``output_type="npz"``: the `dpa_edge.transition.Transition` record, e.g. for
            ``write_motion(path, out.motion, out.transition.records())`` or ``write_transition(path, out.transition)``.
    """

    latents: torch.Tensor | None = None
    joints: torch.Tensor | None = None
    weights: torch.Tensor | None = None
    timesteps: torch.Tensor | None = None
    energy: torch.Tensor | None = None
    overlap_cost: torch.Tensor | None = None
    objective: torch.Tensor | None = None
    motion: AssembledMotion | None = None
    transition: Transition | None = None


class MotionTransitionPipeline(DiffusionPipeline):
    """Long-range motion transitions from one class to another (or along a timeline of classes) with M-DPA.

    Every argument is a registered component (diffusers' ``components``: ``MotionTransitionPipeline(
    **pipe.components)`` and ``MotionTransitionPipeline.from_pipe(pipe)`` rebuild the pipeline).

    Args:
        model: a class-conditioned `DanceDecoder`.
        scheduler: EDGE's DDIM (`edge_scheduler`) or another scheduler for an x0 (``"sample"``)
            model.
        normalizer: the model's `MinMaxNormalizer` (required; optional in the signature only because diffusers
            takes an ``__init__``'s required arguments for its components).
        classes: the class names in id order (required, one per class of the model).
        train_config: the `TrainConfig` the model was trained with (written to ``training.json`` on saving;
            required by `save_pretrained`).
        metadata: the rest of the training record (``training.json`` without its ``config``).

    Attributes:
        normalizer, classes, train_config, metadata: as given.
        directory: the model folder it was loaded from (None when built from its parts).
    """

    model_cpu_offload_seq = "model"
    autocast_dtype: torch.dtype | None = None
    """Autocast the model's calls to this dtype (`dpa_edge.model.compile.resolve_dtype` checks the device can; None:
    the model's float32). The compiled model is set the diffusers way: ``pipe.model = torch.compile(pipe.model)``."""
    _optional_components = ["normalizer", "classes", "train_config", "metadata"]
    _callback_tensor_inputs = list(CALLBACK_TENSOR_INPUTS)

    def __init__(
        self,
        model: DanceDecoder,
        scheduler: SchedulerMixin,
        normalizer: MinMaxNormalizer | None = None,
        classes: Sequence[str] | None = None,
        train_config: TrainConfig | None = None,
        metadata: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__()
        _check_parts(model, scheduler, normalizer, classes)
        self.register_modules(model=model, scheduler=scheduler, normalizer=normalizer, train_config=train_config)
        self._register_parts(classes=tuple(classes), metadata=dict(metadata or {}))
        self.directory: Path | None = None
        self._num_timesteps = 0

    def _register_parts(self, **parts: Any) -> None:
        """Register plain values (a tuple, a dict) as components (they lack the ``__module__`` diffusers reads)."""
        for name, value in parts.items():
            self.register_to_config(**{name: (type(value).__module__, type(value).__name__)})
            object.__setattr__(self, name, value)

    @property
    def num_timesteps(self) -> int:
        """The denoising steps of the last call (diffusers' ``num_timesteps``)."""
        return self._num_timesteps

    # ------------------------------------------------------------------------------------ loading and saving

    @classmethod
    def from_motion_model(cls, motion_model: PretrainedModel,
                          scheduler: SchedulerMixin | None = None) -> MotionTransitionPipeline:  # fmt: skip
        """The pipeline of a loaded model folder (`load_motion_model`), its model shared, not copied.

        Args:
            motion_model: the loaded model folder.
            scheduler: the scheduler (default a new `edge_scheduler`).
        """
        pipeline = cls(motion_model.model, edge_scheduler() if scheduler is None else scheduler,
                       motion_model.normalizer, motion_model.classes, motion_model.config, motion_model.metadata)
        pipeline.directory = Path(motion_model.directory)
        pipeline.register_to_config(_name_or_path=str(motion_model.directory))
        return pipeline

    @classmethod
    def from_pretrained(cls, path: str | os.PathLike | None = None, **kwargs: Any) -> MotionTransitionPipeline:
        """Load the shipped default model (``None``), a model folder, or a folder written by `save_pretrained`.

        A folder with a ``model_index.json`` is read as `save_pretrained` wrote it (its scheduler included);
        any other folder must be a model folder of `dpa_edge.model.pretrained`'s layout (EDGE's scheduler is used).
        ``name_or_path`` is the folder.

        Args:
            path: the folder (None: the shipped model).
            **kwargs: diffusers' loading options that apply here (`LOAD_OPTIONS`): a component to use instead of
                the folder's (``scheduler=``, ``model=``, ``normalizer=``, ``classes=``, ``train_config=``,
                ``metadata=``); ``torch_dtype=`` or ``dtype=`` (a torch dtype, or ``{"model": dtype, "default":
                dtype}``) for the model's weights. ``variant`` is refused: a model folder holds one set of weights.

        Raises:
            UsageError: naming the folder: it does not exist, lacks or has corrupt files (the loader's own messages,
                `dpa_edge.transition.load_motion_model`), holds another pipeline, or holds a feature-conditioned model;
                or naming an option this pipeline does not take.
        """
        unknown = sorted(set(kwargs) - set(LOAD_OPTIONS))
        if unknown:
            raise UsageError(f"MotionTransitionPipeline.from_pretrained does not take {', '.join(unknown)}; it takes "
                             f"the folder and {', '.join(LOAD_OPTIONS)}")
        if kwargs.get("variant") is not None:
            raise UsageError("variant= is not supported: a model folder holds one set of weights "
                             "(diffusion_pytorch_model.safetensors); save another folder for another precision")
        dtype = _load_dtype(kwargs.pop("torch_dtype", None), kwargs.pop("dtype", None))
        kwargs.pop("variant", None)
        if path is not None and (Path(path) / "model_index.json").is_file():
            pipeline = cls._from_saved(Path(path), kwargs.pop("scheduler", None))
        else:
            pipeline = cls.from_motion_model(load_motion_model(path), kwargs.pop("scheduler", None))
        if kwargs or dtype is not None:
            pipeline = pipeline._with_parts(dtype, **kwargs)
        return pipeline

    def _with_parts(self, dtype: torch.dtype | None, **parts: Any) -> MotionTransitionPipeline:
        """The pipeline with some components replaced and the model cast to ``dtype`` (the same folder's name)."""
        components = {**self.components, **parts}
        if dtype is not None:
            components["model"] = components["model"].to(dtype)
        pipeline = type(self)(**components)
        pipeline.directory = self.directory
        pipeline.register_to_config(_name_or_path=self.name_or_path)
        return pipeline

    @classmethod
    def _from_saved(cls, directory: Path, scheduler: SchedulerMixin | None = None) -> MotionTransitionPipeline:
        """Read a folder that `save_pretrained` wrote."""
        index_path = directory / "model_index.json"
        try:
            with reading(index_path, "a JSON pipeline index"):
                index = json.loads(read_text(index_path, "pipeline index"))
                name = index.get("_class_name")
        except ValueError as error:
            raise UsageError(str(error)) from None
        if name != cls.__name__:
            held = f"a {name}" if name else "no pipeline class"
            raise UsageError(f"{str(directory)!r} holds {held} (model_index.json), not a {cls.__name__}")
        motion_model = load_motion_model(directory / "model")
        if scheduler is not None:
            return cls._named(cls.from_motion_model(motion_model, scheduler), directory)
        try:
            library, class_name = index["scheduler"]
            scheduler_class = getattr(importlib.import_module(library), class_name)
            scheduler = scheduler_class.from_pretrained(directory, subfolder="scheduler")
        except Exception as error:  # a missing, malformed or unknown scheduler entry or file: name the folder
            raise UsageError(f"cannot load the scheduler of the pipeline in {str(directory)!r}: {error}") from error
        return cls._named(cls.from_motion_model(motion_model, scheduler), directory)

    @staticmethod
    def _named(pipeline: MotionTransitionPipeline, directory: Path) -> MotionTransitionPipeline:
        """The pipeline of a saved folder, named by the folder (not its ``model`` subfolder)."""
        pipeline.register_to_config(_name_or_path=str(directory))
        return pipeline

    def save_pretrained(self, save_directory: str | os.PathLike, safe_serialization: bool = True,
                        variant: str | None = None, max_shard_size: int | str | None = None,
                        push_to_hub: bool = False, **kwargs: Any) -> Path:
        """Write the pipeline to `save_directory` (module docstring) for `from_pretrained`; returns the folder.

        Takes diffusers' saving options (`SAVE_OPTIONS`) as far as they apply: the weights are always
        ``diffusion_pytorch_model.safetensors`` (the model folder's one format, read by ``dpa-motion --model``),
        whatever ``safe_serialization``; ``variant``, ``max_shard_size`` and ``push_to_hub`` are refused (one set of
        weights, in one small file; nothing is uploaded). Nothing is written when an option is refused.

        Raises:
            ValueError: the pipeline has no `train_config` (``training.json`` needs one); a refused option.
        """
        refused = [name for name, value in (("variant", variant), ("max_shard_size", max_shard_size),
                                            ("push_to_hub", push_to_hub or None)) if value is not None]
        refused += sorted(kwargs)
        if refused:
            raise UsageError(f"MotionTransitionPipeline.save_pretrained does not take {', '.join(refused)}: a model "
                             "folder holds one set of weights in diffusion_pytorch_model.safetensors, and nothing is "
                             "uploaded")
        if self.train_config is None:
            raise ValueError("cannot save a pipeline without `train_config`: a model folder's training.json holds "
                             "the TrainConfig it was trained with")
        directory = Path(save_directory)
        model_dir = directory / "model"  # a model folder of the project's layout
        self.model.save_pretrained(model_dir, safe_serialization=True)
        self.scheduler.save_pretrained(directory / "scheduler")
        self.save_config(directory)
        self.normalizer.save_pretrained(model_dir)
        (model_dir / CLASSES_FILE).write_text(json.dumps(list(self.classes), indent=2) + "\n")
        training = {"config": self.train_config.to_dict(), **self.metadata}
        (model_dir / TRAINING_FILE).write_text(json.dumps(training, indent=2) + "\n")
        return directory

    @property
    def motion_model(self) -> PretrainedModel:
        """The pipeline's model, normaliser, class names and training record as a `PretrainedModel`."""
        return PretrainedModel(self.model, self.normalizer, self.classes, self.train_config, self.metadata,
                               self.directory)  # fmt: skip

    # ---------------------------------------------------------------------------------------------- sampling

    def __call__(
        self,
        source: ClassRef | None = None,
        target: ClassRef | None = None,
        num_segments: int | None = None,
        guidance: str | TransitionGuidance | None = None,
        num_inference_steps: int = DEFAULT_STEPS,
        generator: torch.Generator | None = None,
        timeline: Sequence[tuple[ClassRef, int]] | None = None,
        continue_from: Clip | str | Path | None = None,
        output_type: str = "npz",
        return_dict: bool = True,
        *,
        guidance_scale: float | str | None = None,
        lam: float | None = None,
        stitching: str | None = None,
        trust_region: float | None = None,
        window_segments: int | None = None,
        commit_segments: int | None = None,
        latents: torch.Tensor | None = None,
        callback_on_step_end: Callable[[MotionTransitionPipeline, int, torch.Tensor, dict], dict] | None = None,
        callback_on_step_end_tensor_inputs: Sequence[str] = ("latents",),
    ) -> MotionTransitionOutput | tuple:
        """Sample one transition (what ``dpa-motion transition`` does, with the same options).

        Args:
            source: the class the motion starts in, by name or id (None with `timeline`).
            target: the class it ends in (None with `timeline`).
            num_segments: K >= 2 segments of the model's length, overlapping by half; None: 6
                (`DEFAULT_SEGMENTS`), or with `timeline` its last index + 1 (the only number allowed).
            guidance: a method name of `METHODS` (built by `make_guidance` with
                `guidance_scale`, `lam`, `stitching`, `trust_region`), or a guider (`ControlEnergyGuidance`,
                `ScheduleGuidance`) used as configured; None: ``"mdpa"`` with the CLI's defaults.
            num_inference_steps: denoising steps >= 1.
            generator: seeds the initial and per-step noise: ``torch.Generator().manual_seed(s)`` gives the output
                of ``dpa-motion transition --seed s``; None draws a seed from torch's global generator. The
                recorded seed is the generator's ``initial_seed()``.
            timeline: instead of `source` and `target`, ``[(class, segment), ...]`` waypoints with segments
                0 = s_0 < s_1 < ... (`dpa_guidance.timeline`): the motion passes through every class in turn.
            continue_from: a `Clip` or its file (``.npz``, ``.pkl``, ``.bvh``): its last frames
                (up to one segment) are known frames, and the motion starts with them on the clip's root path;
                the final residual of the known frames fades into the next ``overlap`` generated frames (L/2 = 15
                for the shipped model; `clip_known_frames`), so the junction continues it.
            output_type: one of `OUTPUT_TYPES`: ``"npz"`` (with the assembled motion and the `Transition` record)
                or ``"joints"``.
            return_dict: return a `MotionTransitionOutput` (else its ``to_tuple()``).
            guidance_scale: CFG weight (or ``"edge_ramp"``) of a named method (default 2).
            lam: weight of the overlap cost of a named method; None keeps the evaluation's.
            stitching: how the segments' predictions join (`dpa_guidance.stitching`) for a named method
                (default `dpa_edge.generation.sampler.DEFAULT_STITCHING`).
            trust_region: M-DPA's radius around the ramp for ``"mdpa"``; None keeps the evaluation's (0.2).
            window_segments: stream the sequence window by window (`LongRangeSampler.stream`) with windows of this
                many segments (>= 2); None samples all K segments together.
            commit_segments: segments committed per window when streaming, 1 .. window_segments - 1; None:
                window_segments - 1 (`dpa_guidance.sampling.default_commit`).
            latents: the initial noise instead of a draw from `generator`: (K, L, F) or (1, K, L, F) in the model's
                normalised space, L the model's length and F its features (not with `window_segments`).
            callback_on_step_end: diffusers' step callback, ``callback(pipe, i, t, callback_kwargs) -> dict`` after
                every step; ``callback_kwargs`` holds the `callback_on_step_end_tensor_inputs`, and a returned
                ``"latents"`` replaces the state (not with `window_segments`).
            callback_on_step_end_tensor_inputs: which of `CALLBACK_TENSOR_INPUTS` the callback gets (default the
                state, ``"latents"``).

        Progress bars follow ``set_progress_bar_config(disable=True)``.

        Raises:
            UsageError (a ValueError): an unknown output type, class or method (naming the valid choices), a bad
                timeline or count, or the guider options given with a guider object.
        """
        if output_type not in OUTPUT_TYPES:
            raise UsageError(f"unknown output_type {output_type!r}; choose one of: {', '.join(OUTPUT_TYPES)}")
        hook = self._step_hook(callback_on_step_end, callback_on_step_end_tensor_inputs)
        if window_segments is not None and (latents is not None or hook is not None):
            raise UsageError("`latents` and `callback_on_step_end` need the whole sequence sampled at once: "
                             "leave `window_segments` None")
        if generator is None:
            generator = torch.Generator().manual_seed(int(torch.randint(0, 2**62, ()).item()))
        self._num_timesteps = int(num_inference_steps)
        transition = self._transition(
            source, target, num_segments, guidance, num_inference_steps, generator, timeline, continue_from,
            guidance_scale, lam, stitching, trust_region, window_segments, commit_segments, latents, hook,
        )  # fmt: skip
        output = _output(transition, output_type)
        return output if return_dict else output.to_tuple()

    def _transition(self, source: ClassRef | None, target: ClassRef | None, num_segments: int | None,
                    guidance: str | TransitionGuidance | None, num_inference_steps: int, generator: torch.Generator,
                    timeline: Sequence[tuple[ClassRef, int]] | None, continue_from: Clip | str | Path | None,
                    guidance_scale: float | str | None, lam: float | None, stitching: str | None,
                    trust_region: float | None, window_segments: int | None, commit_segments: int | None,
                    latents: torch.Tensor | None = None, hook: Callable[[dict], dict | None] | None = None
                    ) -> Transition:
        """Sample one transition and return its `Transition` record (the body of `__call__`)."""
        source, target = self._class_name(source), self._class_name(target)
        if timeline is not None:
            timeline = [(self._class_name(name), index) for name, index in timeline]
        progress = not getattr(self, "_progress_bar_config", {}).get("disable", False)
        knobs = MethodKnobs(guidance_scale, lam, stitching, trust_region)
        self._sampling_preset()  # the parts checked first: `pipe.model` may have been replaced
        with _python_wording():
            return sample_transition(self.motion_model, self.scheduler, source, target, num_segments, guidance,
                                     num_inference_steps, generator, timeline, continue_from, knobs=knobs,
                                     window_segments=window_segments, commit_segments=commit_segments,
                                     latents=_batched_latents(latents), callback=hook, dtype=self.autocast_dtype,
                                     progress=progress)

    def _step_hook(self, callback: Callable | None, inputs: Sequence[str]) -> Callable[[dict], dict | None] | None:
        """The sampler's per-step callback that runs diffusers' ``callback_on_step_end`` (None without one)."""
        if callback is None:
            return None
        if not callable(callback):
            raise UsageError(f"`callback_on_step_end` must be callable as callback(pipe, i, t, callback_kwargs), "
                             f"got {type(callback).__name__}")
        unknown = [name for name in inputs if name not in CALLBACK_TENSOR_INPUTS]
        if unknown:
            raise UsageError(f"`callback_on_step_end_tensor_inputs` {unknown} are not among the pipeline's "
                             f"{list(CALLBACK_TENSOR_INPUTS)}")
        names = {"latents": "x", "denoised": "denoised", "weights": "weights"}

        def hook(state: dict) -> dict | None:
            given = {name: state[names[name]] for name in inputs}
            returned = callback(self, state["i"], state["t"], given)
            latents = returned.get("latents") if isinstance(returned, Mapping) else None
            return None if latents is None else {"x": latents}

        return hook

    def _sampling_preset(self) -> SamplingPreset:
        """EDGE's sampling preset for the pipeline's model and scheduler (`sampling_preset`), its parts checked."""
        _check_parts(self.model, self.scheduler, self.normalizer, self.classes)
        return sampling_preset(self.motion_model, self.scheduler, self.autocast_dtype)

    def _class_name(self, value: ClassRef | None) -> str | None:
        """A class given by name (returned as is: `dpa_edge.transition.class_id` checks it) or by id (its name)."""
        if value is None or isinstance(value, str):
            return value
        if isinstance(value, bool) or not hasattr(value, "__index__"):
            raise UsageError(f"a class must be a name or an id, got {value!r}")
        index = operator.index(value)
        if not 0 <= index < len(self.classes):
            listed = ", ".join(f"{i}: {name}" for i, name in enumerate(self.classes))
            raise UsageError(f"unknown class id {index}; the model's classes are: {listed}")
        return self.classes[index]


@contextlib.contextmanager
def _python_wording():
    """Re-word the CLI's usage errors for Python callers: ``--segments`` becomes ``num_segments``, and so on."""
    try:
        yield
    except UsageError as error:
        message = str(error)
        for flag, name in sorted(_PYTHON_NAMES.items(), key=lambda item: -len(item[0])):
            message = message.replace(flag, name)
        raise UsageError(message) from None


def _batched_latents(latents: torch.Tensor | None) -> torch.Tensor | None:
    """(K, L, F) latents with the batch axis the sampler takes; (1, K, L, F) as they are."""
    if latents is None:
        return None
    if not isinstance(latents, torch.Tensor):
        raise UsageError(f"`latents` must be a tensor (K, L, F), got {type(latents).__name__}")
    return latents[None] if latents.dim() == 3 else latents


def _load_dtype(torch_dtype: Any, dtype: Any) -> torch.dtype | None:
    """The model's dtype from ``torch_dtype`` / ``dtype`` (a dtype, or diffusers' ``{"model": .., "default": ..}``)."""
    if torch_dtype is not None and dtype is not None:
        raise UsageError(f"passed both `dtype` and `torch_dtype` ({dtype} and {torch_dtype}): give one")
    value = dtype if dtype is not None else torch_dtype
    if isinstance(value, Mapping):
        value = value.get("model", value.get("default"))
    if value is not None and not isinstance(value, torch.dtype):
        raise UsageError(f"`dtype` must be a torch dtype such as torch.float32, got {value!r}")
    return value


def _check_parts(model: object, scheduler: object, normalizer: MinMaxNormalizer | None,
                 classes: Sequence[str] | None) -> None:  # fmt: skip
    """Refuse a model, scheduler, normaliser and class names that do not make a transition pipeline."""
    model = check_motion_model(model, "a dpa_edge DanceDecoder")
    if not model.is_class_conditional:
        raise ValueError("`model` is conditioned on features, not on classes: the pipeline needs a class model")
    resolve_prediction_type(scheduler, "sample")  # the model predicts x0: the scheduler must step x0 predictions
    if not isinstance(normalizer, MinMaxNormalizer):
        raise TypeError(f"`normalizer` must be the model's MinMaxNormalizer, got {type(normalizer).__name__}")
    if normalizer.num_channels != model.config.nfeats:
        raise ValueError(f"`normalizer` has {normalizer.num_channels} channels, the model {model.config.nfeats}")
    if classes is None or isinstance(classes, str) or not all(isinstance(c, str) for c in classes):
        raise TypeError(f"`classes` must be the class names in id order, got {classes!r}")
    if len(classes) != model.config.num_classes or len(set(classes)) != len(classes):
        raise ValueError(f"`classes` must be {model.config.num_classes} distinct names (the model's classes), "
                         f"got {list(classes)}")


def _output(transition: Transition, output_type: str) -> MotionTransitionOutput:
    """The pipeline's output: the motion and record for ``"npz"``, the segments first for ``"latent"``."""
    result, npz = transition.result, output_type == "npz"
    latents = result.segments[0] if output_type == "latent" and result is not None else None
    records = {} if result is None else {"energy": result.energy[:, 0], "overlap_cost": result.overlap_cost[:, 0],
                                         "objective": result.objective[:, 0]}  # fmt: skip
    timesteps = transition.streamed.timesteps if result is None else result.timesteps
    return MotionTransitionOutput(latents=latents, joints=transition.motion.joints, weights=transition.weights,
                                  timesteps=timesteps, **records, motion=transition.motion if npz else None,
                                  transition=transition if npz else None)  # fmt: skip
