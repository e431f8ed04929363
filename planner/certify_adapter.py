"""Adapter from the gate's ``Certifier`` signature to planner/certify.py (issue 3).

    certify(centres (E, 3), axes (E, 3, 3), start, delta_o) -> verdicts, one per (ellipsoid, obstacle)

``start`` is (centres, axes) at q_t for the swept check, or None for poses only.
"""

from __future__ import annotations

__all__ = ["scene_certifier"]


def scene_certifier(scene):
    """A Certifier over every obstacle of ``scene``; InputError while planner/certify.py is absent."""
    from .errors import InputError

    try:
        from . import certify  # noqa: F401
    except ImportError:
        raise InputError(
            "the safety gate needs planner/certify.py (issue 3), which is not in this tree yet; "
            "run with --no-gate for an uncertified ablation"
        ) from None
    raise InputError("planner/certify.py is present but the gate adapter is not wired to it yet")
