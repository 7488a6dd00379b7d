"""Articulation weights of the paper's weighted pseudo-inverse.

A joint's weight is 1 over the middle of its range and falls smoothly (C1 smoothstep) to
``floor`` (0.1, "10 % near the range limits") at either limit; past a limit it stays at
``floor``. A small weight makes a joint expensive to move, so the resolver hands motion
to the other joints as one approaches its limit.
"""

from __future__ import annotations

import numpy as np


def articulation_weight(
    q: float, lower: float, upper: float, floor: float = 0.1, margin: float = 0.15
) -> float:
    """Weight of one joint at position ``q`` [rad or m].

    Args:
        q: Joint position [rad or m].
        lower, upper: Position limits [rad or m], ``lower < upper``.
        floor: Weight at (and past) a limit, in (0, 1].
        margin: Fraction of the range, measured from each limit, over which the weight
            rises from ``floor`` to 1.

    Returns:
        The weight in [floor, 1]: 1 where ``q`` is at least ``margin * (upper - lower)``
        from both limits.
    """
    d = min(q - lower, upper - q) / (margin * (upper - lower))
    if d >= 1.0:
        return 1.0
    if d <= 0.0:
        return floor
    return floor + (1.0 - floor) * d * d * (3.0 - 2.0 * d)


def articulation_weights(q, lower, upper, floor: float = 0.1, margin: float = 0.15) -> np.ndarray:
    """Weights of every joint, shape like ``q`` (vectorised :func:`articulation_weight`)."""
    q = np.asarray(q, dtype=float)
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    d = np.clip(np.minimum(q - lower, upper - q) / (margin * (upper - lower)), 0.0, 1.0)
    return floor + (1.0 - floor) * d * d * (3.0 - 2.0 * d)
