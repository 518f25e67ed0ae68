"""Argument checks shared by the adapter's modules (the core keeps its own, `dpa_guidance.guidance`)."""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import fields
from typing import Any, TypeVar

__all__ = ["UsageError", "check_choice", "from_fields"]

T = TypeVar("T")


class UsageError(ValueError):
    """A mistake in what the user asked for: reported as one line on stderr, exit code 2."""


def check_choice(name: str, value: T, choices: Collection[Any]) -> T:
    """`value` if it is one of `choices`, else a ValueError naming the argument, the valid choices and the value.

    Args:
        name: the argument's name, as the caller knows it (``"split"``, ``"feature_set"``).
        value: what was given.
        choices: the valid values, shown in the message as given (a tuple, a sorted list).

    Returns:
        `value`.
    """
    try:
        valid = value in choices
    except (TypeError, ValueError):  # an unhashable value, or an array (whose comparison has no single truth)
        valid = False
    if not valid:
        raise ValueError(f"`{name}` must be one of {choices!r}, got {value!r}")
    return value


def from_fields(cls: type[T], data: Mapping[str, Any]) -> T:
    """The dataclass `cls` built from `data` (its fields by name); unknown keys are refused with the valid ones.

    Raises:
        ValueError: ``unknown <cls> fields [...]; valid fields: [...]``.
    """
    names = [f.name for f in fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields {unknown}; valid fields: {names}")
    return cls(**data)
