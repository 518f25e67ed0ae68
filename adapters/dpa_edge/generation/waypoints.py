"""The ``--timeline`` syntax of every ``dpa-motion`` subcommand: classes, evenly spaced or at given segments.

Two forms, one per timeline: ``CLASS,CLASS,...`` (the waypoints evenly spaced over the K segments,
`spaced_segments`) or ``CLASS:SEGMENT,...`` (each class at its segment). `split_timeline` reads the syntax only;
what a command requires of the classes and segments (the model's class names, 0 = s_0 < s_1 < ... < K, how many
waypoints) it checks itself (`dpa_edge.transition.resolve_segments`, `dpa_edge.evaluation.protocol.timeline_waypoints`).
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["MIN_WAYPOINTS", "TIMELINE_EXAMPLE", "format_timeline", "parse_timeline", "spaced_segments",
           "split_timeline"]

TIMELINE_EXAMPLE = "everyday:0,dance:4,martial:8"
"""A timeline with segments, for messages and help texts."""
MIN_WAYPOINTS = 2
"""A timeline has at least a first and a last class."""


def split_timeline(text: str) -> tuple[tuple[str, ...], tuple[int, ...] | None]:
    """``"a,b,c"`` -> ``(("a", "b", "c"), None)``; ``"a:0,b:2,c:4"`` -> ``(("a", "b", "c"), (0, 2, 4))``.

    Raises:
        ValueError: an empty entry, a mix of both forms, a segment that is not a number >= 0, or fewer than
            `MIN_WAYPOINTS` entries (the message starts with what is wrong, for ``--timeline`` to precede it).
    """
    entries = [entry.strip() for entry in text.split(",")]
    for entry in entries:
        if not entry:
            raise ValueError(f"entries must be class names, got an empty one in {text!r}: give CLASS,CLASS,... or "
                             f"CLASS:SEGMENT,..., e.g. {TIMELINE_EXAMPLE}")
    pairs = [entry.rpartition(":") for entry in entries]
    if any(colon for _, colon, _ in pairs):
        for entry, (name, colon, index) in zip(entries, pairs):
            if not (colon and name.strip() and index.strip().isdigit()):
                also = "" if colon else " like the others (every entry with a segment, or none)"
                raise ValueError(f"entry {entry!r} must be CLASS:SEGMENT with a segment number >= 0{also}, "
                                 f"e.g. {TIMELINE_EXAMPLE}")
    if len(entries) < MIN_WAYPOINTS:
        raise ValueError(f"needs at least {MIN_WAYPOINTS} waypoints (CLASS,CLASS,... or CLASS:SEGMENT,..., "
                         f"comma-separated, e.g. {TIMELINE_EXAMPLE}), got {text!r}")
    if not any(colon for _, colon, _ in pairs):
        return tuple(entries), None
    return tuple(name.strip() for name, _, _ in pairs), tuple(int(index) for _, _, index in pairs)


def spaced_segments(count: int, num_segments: int) -> list[int]:
    """`count` >= 2 waypoint segments evenly spaced over K: ``round_half_up(j (K - 1) / (count - 1))``."""
    K, J = int(num_segments), int(count)
    return [(2 * j * (K - 1) + J - 1) // (2 * (J - 1)) for j in range(J)]


def parse_timeline(text: str, num_segments: int | None = None) -> list[tuple[str, int]]:
    """``--timeline`` as ``[(class, segment), ...]``: ``"everyday:0,dance:4"`` -> ``[("everyday", 0), ("dance", 4)]``.

    Args:
        text: either form (`split_timeline`).
        num_segments: K, over which ``CLASS,CLASS,...`` is spaced (`spaced_segments`); not used with segments.

    Raises:
        ValueError: malformed text (`split_timeline`); ``CLASS,CLASS,...`` without K, or with more classes than K.
    """
    names, segments = split_timeline(text)
    if segments is None:
        if num_segments is None:
            raise ValueError(f"{text!r} gives no segments: give CLASS:SEGMENT,..., e.g. {TIMELINE_EXAMPLE}")
        if len(names) > num_segments:
            raise ValueError(f"{text!r} has {len(names)} classes for {num_segments} segments (at most one per "
                             "segment): give fewer classes or more --segments")
        segments = spaced_segments(len(names), num_segments)
    return list(zip(names, segments))


def format_timeline(timeline: Sequence[tuple[str, int]]) -> str:
    """``[("everyday", 0), ("dance", 4)]`` -> ``"everyday:0,dance:4"`` (the inverse of `parse_timeline`)."""
    return ",".join(f"{name}:{index}" for name, index in timeline)
