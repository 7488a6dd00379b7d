"""Where a pile goes in the world for a difficulty d in [0, 1], and the lift that counts.

World frame: the vehicle lies along x, the crane's slew axis is the z axis through the
origin, the crane reaches 8 m. The paper's two extremes, linearly interpolated:

- d = 0: the pile frame just under the grapple's start (``start_xy``), at z = 0, yaw 0
  (with ``target_xy``, the pile is shifted so that its *target log* is under the start).
- d = 1: a random yaw in [-pi, pi), a centre on either side of the vehicle (+y or -y,
  chosen at random) at a horizontal radius in ``[pile_radius_min, pile_radius_max]``
  from the slew axis and within ``pile_sector_half`` of the side's axis (beside, ahead
  of and behind the crane), at a height z in ``[pile_z_min, pile_z_max]``.

For d in between, the d = 1 pose is drawn and the pose is ``(1 - d) * pose0 + d * pose1``
(x, y, z and yaw alike), so the spread grows smoothly with d. With ``target_xy`` the drawn
x, y are those of the target log (so the radius range bounds the target, which then always
lies within the crane's reach), and the pile frame is placed around it.
"""

from __future__ import annotations

import math

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.sim.config import EpisodeConfig, SimConfig


def _episode(cfg: SimConfig | EpisodeConfig | None) -> EpisodeConfig:
    if cfg is None:
        return EpisodeConfig()
    if isinstance(cfg, SimConfig):
        return cfg.episode
    if isinstance(cfg, EpisodeConfig):
        return cfg
    raise InvalidInput(f"cfg must be a SimConfig or EpisodeConfig, got {type(cfg).__name__}")


def _difficulty(d: float) -> float:
    try:
        d = float(d)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"difficulty must be a number in [0, 1], got {d!r}") from exc
    if not (math.isfinite(d) and 0.0 <= d <= 1.0):
        raise InvalidInput(f"difficulty must lie in [0, 1], got {d}")
    return d


def far_pose(
    rng: np.random.Generator, cfg: SimConfig | EpisodeConfig | None = None
) -> tuple[float, float, float, float]:
    """Draw the d = 1 pile pose (x, y, z [m], yaw [rad]) (see the module docstring)."""
    e = _episode(cfg)
    if not 0 <= e.pile_radius_min <= e.pile_radius_max:
        raise InvalidInput(
            f"need 0 <= pile_radius_min <= pile_radius_max, got {e.pile_radius_min}, {e.pile_radius_max}"
        )
    if not e.pile_z_min <= e.pile_z_max:
        raise InvalidInput(f"need pile_z_min <= pile_z_max, got {e.pile_z_min}, {e.pile_z_max}")
    side = 1.0 if rng.random() < 0.5 else -1.0
    # uniform over the annulus sector's area
    r = math.sqrt(rng.uniform(e.pile_radius_min**2, e.pile_radius_max**2))
    ang = side * math.pi / 2 + rng.uniform(-e.pile_sector_half, e.pile_sector_half)
    z = rng.uniform(e.pile_z_min, e.pile_z_max)
    yaw = rng.uniform(-math.pi, math.pi)
    return (r * math.cos(ang), r * math.sin(ang), z, yaw)


def pile_pose(
    difficulty: float,
    rng: np.random.Generator,
    start_xy,
    cfg: SimConfig | EpisodeConfig | None = None,
    *,
    target_xy=None,
) -> tuple[float, float, float, float]:
    """The world pose (x, y, z [m], yaw [rad]) of a pile frame for difficulty ``d``.

    Args:
        difficulty: d in [0, 1].
        rng: draws the d = 1 pose (one draw per call, whatever d).
        start_xy: (2,) world x, y of the grapple at the episode start [m].
        cfg: the episode config (placement ranges); a SimConfig is accepted too.
        target_xy: (2,) the pile's target in its pile frame [m]; if given, the d = 0 pose
            puts the target (not the pile centre) under the grapple.

    Raises:
        InvalidInput: d outside [0, 1], or a non-finite / misshapen ``start_xy``.
    """
    d = _difficulty(difficulty)
    sx, sy = _xy(start_xy, "start_xy")
    tx, ty = (0.0, 0.0) if target_xy is None else _xy(target_xy, "target_xy")
    x1, y1, z1, yaw1 = far_pose(rng, cfg)
    # The drawn position is where the *target* goes (so a target is never placed out of the
    # crane's reach by the log's offset in its pile); the pile frame follows from it.
    gx, gy = (1 - d) * sx + d * x1, (1 - d) * sy + d * y1
    yaw = d * yaw1
    c, s_ = math.cos(yaw), math.sin(yaw)
    return (gx - (c * tx - s_ * ty), gy - (s_ * tx + c * ty), d * z1, yaw)


def lift_height(difficulty: float, cfg: SimConfig | EpisodeConfig | None = None) -> float:
    """Elevation gain [m] that counts as a successful lift: 0.25 m at d = 0, 1.1 m at d = 1,
    linear in between."""
    d = _difficulty(difficulty)
    e = _episode(cfg)
    return e.lift_height_d0 + d * (e.lift_height_d1 - e.lift_height_d0)


def _xy(v, name: str) -> tuple[float, float]:
    try:
        a = np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be 2 numbers [m], got {v!r}") from exc
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise InvalidInput(f"{name} must be 2 finite numbers [m], got {v!r}")
    return float(a[0]), float(a[1])
