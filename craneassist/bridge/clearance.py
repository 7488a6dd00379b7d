"""How far each part of the crane is from each zone: the check of the fence, on the crane's
true geometry rather than the fence's balls.

Bodies: the tip and the grapple (points: the crane tip, the point between the jaws as the
crane measures it) and the boom links (capsules, :meth:`CraneBodies.segments`). Zones: every
keep-out volume as declared (no margin), the reach (``max_reach`` less the body's farthest
horizontal distance from the slew axis) and the ground (the body's lowest point above the
terrain under it, less the clearance). A clearance [m] is positive where the body is
allowed, negative by how far it is inside a zone.
"""

from __future__ import annotations

import math

import numpy as np

from craneassist.bridge.geofence import GeoFence
from craneassist.bridge.heightmap import HeightMap

#: Steps of the samples along a capsule's axis [m]: a coarse pass, then a fine one around
#: the coarse minimum (the distance to a convex volume is convex along the axis).
COARSE, FINE = 0.1, 0.002
#: Below this coarse clearance [m] the fine pass runs.
REFINE = 0.25


def _refine(f, a: np.ndarray, b: np.ndarray, t: np.ndarray, vals: np.ndarray) -> float:
    """The least of ``f(P)`` along the segment a-b, from coarse values ``vals`` at ``t``:
    where that is below :data:`REFINE`, searched again finely around the coarse minimum."""
    i = int(np.argmin(vals))
    if vals[i] > REFINE:
        return float(vals[i])  # far: the coarse minimum is within COARSE of the true one
    n, length = len(t), float(np.linalg.norm(b - a))
    lo, hi = t[max(i - 1, 0)], t[min(i + 1, n - 1)]
    m = max(2, math.ceil((hi - lo) * length / FINE) + 1)
    tf = np.linspace(lo, hi, m)
    return float(min(vals[i], f(a + tf[:, None] * (b - a)).min()))


def _samples(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = max(2, math.ceil(float(np.linalg.norm(b - a)) / COARSE) + 1)
    return np.linspace(0.0, 1.0, n)


def point_clearances(zones: GeoFence, terrain: HeightMap, p) -> dict[str, float]:
    """Clearance [m] of the point ``p`` [m] from each zone (keep-outs by name, ``reach``,
    ``ground``)."""
    p = np.asarray(p, dtype=float)
    out = {k.name: float(k.signed_distance(p)[0]) for k in zones.keepouts}
    if zones.max_reach is not None:
        out["reach"] = zones.max_reach - math.hypot(*(p[:2] - np.asarray(zones.axis)))
    if zones.ground_clearance is not None:
        z0 = float(terrain.height(p[0], p[1]))
        out["ground"] = float(p[2] - z0 - zones.ground_clearance)
    return out


def capsule_clearances(
    zones: GeoFence, terrain: HeightMap, a, b, radius: float
) -> dict[str, float]:
    """Clearance [m] of the capsule ``a``-``b`` [m] of ``radius`` [m] from each zone, on
    samples along its axis (:data:`COARSE`, then :data:`FINE` around the closest)."""
    return segments_clearances(zones, terrain, {"capsule": (a, b, radius)})["capsule"]


def segments_clearances(
    zones: GeoFence, terrain: HeightMap, segments: dict
) -> dict[str, dict[str, float]]:
    """:func:`capsule_clearances` of every capsule of ``segments`` (name -> (a, b, radius)),
    the coarse pass of all of them at once."""
    from craneassist.bridge.crane_fence import distances

    names = list(segments)
    ends = [
        (np.asarray(a, dtype=float), np.asarray(b, dtype=float)) for a, b, _ in segments.values()
    ]
    radii = [float(r) for *_, r in segments.values()]
    ts = [_samples(a, b) for a, b in ends]
    P = np.concatenate([a + t[:, None] * (b - a) for (a, b), t in zip(ends, ts)])
    split = np.cumsum([len(t) for t in ts])[:-1]
    R = np.concatenate([np.full(len(t), r) for t, r in zip(ts, radii)])
    axis = np.asarray(zones.axis)

    def reach(r):
        return lambda Q: zones.max_reach - np.hypot(*(Q[:, :2] - axis).T) - r

    def ground(r):
        return lambda Q: Q[:, 2] - r - terrain.highest_under(Q[:, 0], Q[:, 1], r, 2)

    out: dict[str, dict[str, float]] = {n: {} for n in names}
    per = list(zip(names, ends, ts, radii))
    for k in zones.keepouts:
        vals = np.split(distances(k, P)[0] - R, split)
        for (n, (a, b), t, r), v in zip(per, vals):
            out[n][k.name] = _refine(lambda Q, k=k, r=r: distances(k, Q)[0] - r, a, b, t, v)
    if zones.max_reach is not None:
        for (n, (a, b), t, r), v in zip(per, np.split(reach(0.0)(P) - R, split)):
            out[n]["reach"] = _refine(reach(r), a, b, t, v)
    if zones.ground_clearance is not None:
        low = P[:, 2] - R - terrain.highest_under(P[:, 0], P[:, 1], R, 2)
        for (n, (a, b), t, r), v in zip(per, np.split(low, split)):
            out[n]["ground"] = _refine(ground(r), a, b, t, v) - zones.ground_clearance
    return out


def crane_clearances(
    zones: GeoFence, terrain: HeightMap, tip, grapple, segments: dict
) -> dict[str, dict[str, float]]:
    """Body -> zone -> clearance [m] for the tip, the grapple and each boom capsule
    (``segments``: name -> (a, b, radius), as :meth:`CraneBodies.segments` gives them)."""
    out = {"tip": point_clearances(zones, terrain, tip)}
    if grapple is not None:
        out["grapple"] = point_clearances(zones, terrain, grapple)
    out.update(segments_clearances(zones, terrain, segments))
    return out


class ClosestApproach:
    """The smallest clearance seen of each body from each zone, and the states in which
    any body was inside any zone."""

    def __init__(self) -> None:
        self.closest: dict[str, dict[str, float]] = {}
        self.states = 0
        self.violating = 0  # states with a negative clearance
        self.worst: tuple[float, str, str] = (math.inf, "", "")

    def add(self, clearances: dict[str, dict[str, float]]) -> bool:
        """Record one state's clearances; returns whether any is negative."""
        self.states += 1
        bad = False
        for body, zs in clearances.items():
            row = self.closest.setdefault(body, {})
            for zone, d in zs.items():
                if d < row.get(zone, math.inf):
                    row[zone] = d
                if d < 0.0:
                    bad = True
                if d < self.worst[0]:
                    self.worst = (d, body, zone)
        self.violating += bad
        return bad

    def table(self) -> list[str]:
        """The closest approaches as text lines: one row per body, one column per zone."""
        zones: list[str] = []
        for zs in self.closest.values():
            zones += [z for z in zs if z not in zones]
        width = max(8, *(len(z) for z in zones))
        head = f"{'body':<12}" + "".join(f"{z:>{width + 2}}" for z in zones)
        lines = [head]
        for body, zs in self.closest.items():
            cells = "".join(
                f"{zs[z]:>{width + 2}.3f}" if z in zs else " " * (width + 2) for z in zones
            )
            lines.append(f"{body:<12}{cells}")
        return lines
