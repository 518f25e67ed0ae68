"""Speed options for sampling with a `DanceDecoder`: a compiled model and bfloat16 autocast, both opt-in.

- `compile_model(model)`: ``torch.compile(model, dynamic=True)``, once per model and process (the sampler's call
  sizes vary with its chunks, `dpa_guidance.sampling.chunk_cuts`, so the sizes are symbolic from the start: one
  compilation serves them all). The model's forward compiles as one graph (its checks and distinct conditions
  run eagerly before it, `DanceDecoder._inputs`). Where compilation is unavailable (no C++ compiler for a CPU, no
  Triton for a GPU, a Python that torch's compiler does not support), it prints one line and returns the model
  as it is. Compiled code is kept in torch's inductor cache (``TORCHINDUCTOR_CACHE_DIR``, by default
  ``/tmp/torchinductor_<user>``), so a later process starts faster.
- `resolve_dtype(name, device)`: ``"float32"`` (the model's own precision: None) or ``"bfloat16"`` (autocast of
  the model's calls), refused by name where the device has no native bfloat16 arithmetic (a CPU without
  AVX512-BF16 or AMX emulates it, far slower than float32; a GPU without bfloat16 support).
- `unwrap_model(model)`: the `DanceDecoder` inside a wrapper that forwards its call (``torch.compile``'s
  ``OptimizedModule``, ``DataParallel``-style ``.module``), for the checks that need the model itself.
"""

from __future__ import annotations

import contextlib
import sys
import weakref
from collections.abc import Callable, Iterator

import torch
from torch import nn

from dpa_edge.model.network import DanceDecoder
from dpa_edge.options import DTYPES

__all__ = ["DTYPES", "UnsupportedDtype", "autocast", "check_motion_model", "compile_model", "compile_unavailable",
           "native_bfloat16", "resolve_dtype", "unwrap_model"]

_WRAPPED = ("_orig_mod", "module")
"""Attributes under which a wrapper that forwards the model's call keeps it (torch.compile's, DataParallel's)."""

_COMPILED: weakref.WeakKeyDictionary[nn.Module, nn.Module] = weakref.WeakKeyDictionary()


class UnsupportedDtype(ValueError):
    """A dtype the device cannot compute natively (or not one of `DTYPES`)."""


def unwrap_model(model: object) -> object:
    """The object inside `model`'s wrappers (``_orig_mod``, ``module``), or `model` itself."""
    for _ in range(8):  # a wrapper of a wrapper at most a few deep
        inner = next((getattr(model, name) for name in _WRAPPED if isinstance(getattr(model, name, None),
                                                                              nn.Module)), None)  # fmt: skip
        if inner is None:
            return model
        model = inner
    return model


def check_motion_model(model: object, what: str = "a DanceDecoder") -> DanceDecoder:
    """`model`'s `DanceDecoder` (through its wrappers), or a TypeError naming what was given."""
    inner = unwrap_model(model)
    if not isinstance(inner, DanceDecoder):
        given = type(model).__name__ if inner is model else f"{type(model).__name__} of {type(inner).__name__}"
        raise TypeError(f"`model` must be {what} (or a wrapper that forwards its call, e.g. torch.compile's), "
                        f"got {given}")
    return inner


def compile_unavailable(device: torch.device | str = "cpu") -> str | None:
    """Why torch's compiler cannot run for `device` here (None: it can)."""
    if not torch._dynamo.is_dynamo_supported():
        return f"torch.compile does not support Python {sys.version.split()[0]}"
    if torch.device(device).type == "cuda":
        from torch.utils._triton import has_triton

        return None if has_triton() else "Triton is not installed (torch.compile needs it on a GPU)"
    try:
        from torch._inductor.cpp_builder import get_cpp_compiler

        get_cpp_compiler()
    except Exception as error:  # torch raises its own error types for a missing or unusable compiler
        first = str(error).splitlines()[0] if str(error) else type(error).__name__
        return f"no C++ compiler for torch.compile ({first})"
    return None


def compile_model(model: nn.Module, dynamic: bool = True, say: Callable[[str], None] | None = None) -> nn.Module:
    """`model` compiled by ``torch.compile`` (the same wrapper for the same model in a process), or `model` itself.

    Args:
        model: a `DanceDecoder` (or a wrapper of one; an already compiled model is returned as it is).
        dynamic: symbolic sizes (the sampler's calls vary in size); False specialises to each size met.
        say: where the one line goes when compilation is unavailable (default: stderr).

    Returns:
        The compiled model (compiles on its first call), or `model` where compilation is unavailable.
    """
    check_motion_model(model)
    if isinstance(model, torch._dynamo.eval_frame.OptimizedModule):
        return model
    if model in _COMPILED:
        return _COMPILED[model]
    reason = compile_unavailable(unwrap_model(model).device)
    if reason is not None:
        (say or _stderr)(f"--compile: {reason}; the model runs eagerly")
        return model
    _COMPILED[model] = compiled = torch.compile(model, dynamic=dynamic)
    return compiled


def native_bfloat16(device: torch.device | str = "cpu") -> tuple[bool, str]:
    """Whether `device` computes bfloat16 natively, and what was found (the CPU's capability, the GPU's name)."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported(), torch.cuda.get_device_name(device)
    if device.type != "cpu":
        return False, f"a {device.type} device"
    native = torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()
    return native, f"a CPU with {torch.backends.cpu.get_cpu_capability()}"


def resolve_dtype(name: str, device: torch.device | str = "cpu", allow_emulated: bool = False) -> torch.dtype | None:
    """The autocast dtype of ``--dtype NAME`` on `device`: None for ``"float32"`` (the model's own precision).

    Args:
        name: one of `DTYPES`.
        device: where the model runs.
        allow_emulated: accept bfloat16 where it is emulated (correct, far slower): to measure its effect on the
            outputs on such a machine, never for speed.

    Raises:
        UnsupportedDtype: an unknown name (naming `DTYPES`), or bfloat16 where the device has no native support
            (naming what was found and the choices that remain).
    """
    if name not in DTYPES:
        raise UnsupportedDtype(f"unknown dtype {name!r}; choose one of: {', '.join(DTYPES)}")
    if name == "float32":
        return None
    native, found = native_bfloat16(device)
    if not native and not allow_emulated:
        raise UnsupportedDtype(f"--dtype bfloat16 needs native bfloat16 arithmetic (a CPU with AVX512-BF16 or AMX, "
                               f"or a CUDA GPU that supports it); this is {found}, where bfloat16 is emulated and "
                               "far slower than float32; choose --dtype float32 (the valid choice here)")
    return torch.bfloat16


@contextlib.contextmanager
def autocast(device: torch.device | str, dtype: torch.dtype | None) -> Iterator[None]:
    """Autocast to `dtype` on `device`'s type (None: nothing changes)."""
    if dtype is None:
        yield
        return
    with torch.autocast(torch.device(device).type, dtype=dtype):
        yield


def _stderr(line: str) -> None:
    print(line, file=sys.stderr)
