"""Whether a Tracker can overlap with the env it is attached to, and the wiring when it can."""

from __future__ import annotations

from typing import Any

from dugmr.perception.overlap.helper import TrackerOverlap, usable


def attach(core: Any, batch: int, parent: Any, keys: tuple[str, str]) -> tuple[TrackerOverlap | None, str]:
    """Hook a :class:`TrackerOverlap` on ``core`` into the simulator under ``parent``, where it can be.

    Args:
        core: the Tracker's :class:`~dugmr.perception.transform.TrackerCore`.
        batch: B.
        parent: the env before the Tracker (TorchRL's ``Transform.parent``): the base env, or a
            ``TransformedEnv`` of it with the transforms before the Tracker.
        keys: the Tracker's (scan, odometry) keys; the overlap reads the simulator's own ``scan`` and
            ``odom``, so any other keys, or a transform before the Tracker that rewrites them, rule it out.

    Returns:
        ``(hook, status)``: the attached object (the Tracker's step hook; the base env holds it as its scan
        hook) or None, and a line that says why (``Tracker.overlap_status``).
    """
    reason = usable(core, batch)
    if reason is None:
        reason = _why_not(parent, keys)
    if reason is not None:
        return None, f"off: {reason}"
    base = getattr(parent, "base_env", parent)
    hook = TrackerOverlap(core, batch)
    if base.set_scan_hook(hook):
        return hook, "on: the simulator's step tracks each scan row on a helper thread"
    hook.close()
    return None, "off: the base env's configuration cannot feed scans while it casts them"


def _why_not(parent: Any, keys: tuple[str, str]) -> str | None:
    """What in the env stack rules the overlap out (None: nothing)."""
    if tuple(keys) != ("scan", "odom"):
        return "the tracker reads other keys than the simulator's scan and odom"
    base = getattr(parent, "base_env", parent)
    if base is None or not hasattr(base, "set_scan_hook"):
        return f"the base env ({type(base).__name__}) cannot feed scans while it casts them"
    if getattr(base, "scan_hook", None) is not None:
        return "the base env feeds another scan hook already"
    if parent is not base:
        before = getattr(parent, "transform", None)
        for t in getattr(before, "transforms", [before] if before is not None else []):
            written = {k if isinstance(k, str) else k[0] for k in (t.out_keys or [])}
            if written & {"scan", "odom"}:
                return f"{type(t).__name__} before the tracker rewrites the scan or the odometry"
    return None
