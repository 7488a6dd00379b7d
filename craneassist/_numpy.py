"""``clip``: numpy's clip ufunc itself, without ``np.clip``'s Python-level argument handling
(several microseconds a call, which the per-step code pays many times); same results."""

from __future__ import annotations

from typing import Any

import numpy as np

_core: Any = getattr(np, "_core", None) or np.core  # numpy >= 2, else 1.x
clip: Any = _core.umath.clip

__all__ = ["clip"]
