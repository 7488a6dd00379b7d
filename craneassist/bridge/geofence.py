r"""Geo-fence: keep-out volumes, a maximum reach and a ground clearance, as a CBF filter.

Every constraint i has a barrier value :math:`h_i(p)` [m] at the tip position p (positive
where allowed) and a gradient :math:`\nabla h_i`. A tip velocity v is admissible when

.. math::  \nabla h_i(p) \cdot v \ge -\gamma\, h_i(p) \quad \text{for every } i,

i.e. the approach speed towards a boundary is at most :math:`\gamma h`: the tip slows
smoothly, linearly in its distance, and never crosses. The filter is the projection

.. math::  v^* = \arg\min_v \|v - u\|^2 \;\; \text{s.t.} \;\; A v \le b,\quad
           A_i = -\nabla h_i,\; b_i = \gamma h_i,

solved with a real QP solver (qpsolvers), and exactly the identity where u already
satisfies every row. ``(A, b)`` is also what the resolver takes as extra tip-velocity
constraints, so the same barrier can sit inside its QP.

Why it holds in discrete time: a keep-out volume here is convex (a box, a vertical
cylinder), so the distance to it is a convex function and
:math:`d(p + v\,\Delta t) \ge d(p) + \nabla d \cdot v\,\Delta t \ge (1 - \gamma \Delta t)\, d(p)`:
with :math:`\gamma \Delta t < 1` a point tip that starts outside never enters. The margin
(``FenceConfig.margin``) absorbs the crane's curvature and lag.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from craneassist.bridge.config import FenceConfig
from craneassist.bridge.zones import Box, Cylinder, KeepOut, urdf_box
from craneassist.errors import InvalidInput, UnknownName
from craneassist.kinematics.types import TipCommand, as_vector

__all__ = ["Box", "Cylinder", "FenceAt", "FenceResult", "GeoFence", "KeepOut", "urdf_box"]

Terrain = Callable[[float, float], float]


def flat_terrain(x: float, y: float) -> float:
    """Terrain at height 0 m everywhere."""
    return 0.0


def _level(height: float, x: float, y: float) -> float:
    return height


@dataclass(frozen=True)
class FenceResult:
    """What :meth:`GeoFence.filter` returns.

    Attributes:
        cmd: the filtered command (rotate and grip untouched).
        limited: whether the tip velocity was changed.
        active: names of the constraints that bind (``reach``, ``ground``, keep-out names).
        feasible: False where no velocity satisfied every constraint and zero was returned.
    """

    cmd: TipCommand
    limited: bool
    active: tuple[str, ...] = ()
    feasible: bool = True


@dataclass
class GeoFence:
    """Keep-out volumes, a maximum reach and a minimum tip height above terrain.

    Args:
        keepouts: boxes and vertical cylinders the tip must stay out of.
        max_reach: largest horizontal distance of the tip from the slew axis [m], or None.
        ground_clearance: smallest tip height above the terrain under it [m], or None.
        terrain: terrain height z(x, y) [m]; flat at 0 m by default.
        axis: (x, y) of the slew axis [m].
        config: barrier rate, margin and solver.
        ground_height: height of level ground [m] where no terrain is known (the whole-crane
            fence's default ground).
        wire_terrain: the zone file asks for the crane's own terrain (``[ground] terrain =
            "wire"``): a mixer's whole-crane fence waits for it on the ``terrain`` key.
        crane: the zone file's ``[crane]`` table (the whole-crane fence's settings,
            :class:`~craneassist.bridge.config.CraneFenceConfig` fields).
    """

    keepouts: Sequence[KeepOut] = ()
    max_reach: float | None = None
    ground_clearance: float | None = None
    terrain: Terrain = flat_terrain
    axis: tuple[float, float] = (0.0, 0.0)
    config: FenceConfig = field(default_factory=FenceConfig)
    ground_height: float = 0.0
    wire_terrain: bool = False
    crane: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.keepouts = tuple(self.keepouts)
        for k in self.keepouts:
            if not isinstance(k, (Box, Cylinder)):
                raise InvalidInput(f"keepouts must be Box or Cylinder, got {type(k).__name__}")
        names = [k.name for k in self.keepouts]
        if len(set(names)) != len(names):
            raise InvalidInput(f"keep-out names must be unique, got {names}")
        if self.max_reach is not None and not (
            math.isfinite(self.max_reach) and self.max_reach > 0
        ):
            raise InvalidInput(f"max_reach must be > 0 m, got {self.max_reach!r}")
        if self.ground_clearance is not None and not math.isfinite(self.ground_clearance):
            raise InvalidInput(f"ground clearance must be finite, got {self.ground_clearance!r}")
        self.axis = tuple(as_vector(self.axis, 2, "axis").tolist())
        self._solve_qp = _qp_solver(self.config.solver)

    def warm_up(self) -> None:
        """Solve one projection QP, so that the first command a running node must limit does
        not pay the solver's first-call costs (the QP library is imported when the fence is
        built)."""
        at = FenceAt(self, ("warm-up",), np.array([[1.0, 0.0, 0.0]]), np.array([0.0]))
        at.filter_velocity(np.array([1.0, 0.0, 0.0]))

    # -- loading --------------------------------------------------------------------------
    @classmethod
    def from_file(
        cls, path: str | Path, terrain: Terrain = flat_terrain, config: FenceConfig | None = None
    ) -> GeoFence:
        """Load a zone file (TOML, or YAML where PyYAML is installed); see docs/bridge.md."""
        path = Path(path)
        if not path.is_file():
            raise InvalidInput(f"zone file not found: {path}")
        text = path.read_bytes()
        if path.suffix.lower() in (".yaml", ".yml"):
            try:
                import yaml
            except ImportError as exc:
                raise InvalidInput(
                    f"{path}: YAML zone files need PyYAML (pip install pyyaml); use TOML"
                ) from exc
            try:
                data = yaml.safe_load(text)
            except yaml.YAMLError as exc:
                raise InvalidInput(f"{path}: malformed YAML: {exc}") from exc
        else:
            import tomllib

            try:
                data = tomllib.loads(text.decode())
            except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
                raise InvalidInput(f"{path}: malformed TOML: {exc}") from exc
        return cls.from_dict(data, terrain=terrain, config=config, where=str(path))

    @classmethod
    def from_dict(
        cls,
        data: dict,
        terrain: Terrain = flat_terrain,
        config: FenceConfig | None = None,
        where: str = "zones",
    ) -> GeoFence:
        """Build from the parsed zone-file table; errors name the file and the entry."""
        if not isinstance(data, dict):
            raise InvalidInput(f"{where}: the zone file must be a table, got {type(data).__name__}")
        unknown = set(data) - {"reach", "ground", "keepout", "fence", "crane"}
        if unknown:
            raise InvalidInput(
                f"{where}: unknown sections {sorted(unknown)}; "
                "known: reach, ground, keepout, fence, crane"
            )

        def table(key: str) -> dict:
            t = data.get(key, {})
            if not isinstance(t, dict):
                raise InvalidInput(f"{where}: [{key}] must be a table")
            return t

        def num(t: dict, key: str, section: str) -> float:
            v = t.get(key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InvalidInput(f"{where}: [{section}] {key} must be a finite number, got {v!r}")
            return float(v)

        reach = table("reach")
        ground = table("ground")
        fence = table("fence")
        max_reach = num(reach, "max", "reach") if reach else None
        axis = tuple(reach.get("axis", (0.0, 0.0)))
        clearance = num(ground, "clearance", "ground") if ground else None
        height = num(ground, "height", "ground") if "height" in ground else 0.0
        source = ground.get("terrain", "flat")
        if source not in ("flat", "wire"):
            raise InvalidInput(
                f"{where}: [ground] terrain must be 'flat' or 'wire', got {source!r}"
            )
        if terrain is flat_terrain and height != 0.0:
            terrain = functools.partial(_level, height)
        crane = table("crane")
        from craneassist.bridge.config import CraneFenceConfig

        known = set(CraneFenceConfig.__dataclass_fields__) - {"tick"}
        if set(crane) - known:
            raise InvalidInput(
                f"{where}: unknown [crane] settings {sorted(set(crane) - known)}; "
                f"known: {', '.join(sorted(known))}"
            )
        for key in crane:
            num(crane, key, "crane")
        cfg = config or FenceConfig()
        if fence:
            kw = {k: num(fence, k, "fence") for k in ("gamma", "margin") if k in fence}
            cfg = FenceConfig(**{**cfg.__dict__, **kw})
        items = data.get("keepout", [])
        if not isinstance(items, list):
            raise InvalidInput(f"{where}: keepout must be an array of tables ([[keepout]])")
        keepouts: list[KeepOut] = []
        for i, item in enumerate(items):
            if not isinstance(item, dict):
                raise InvalidInput(f"{where}: keepout #{i + 1} must be a table")
            name = item.get("name", f"keepout{i + 1}")
            kind = item.get("kind")
            try:
                if kind == "box":
                    keepouts.append(Box(name, item["min"], item["max"]))
                elif kind == "urdf_box":
                    keepouts.append(
                        urdf_box(
                            name,
                            item.get("link", "forwarder"),
                            item.get("box", 1),
                            item.get("urdf"),
                        )
                    )
                elif kind == "cylinder":
                    keepouts.append(
                        Cylinder(name, item["center"], item["radius"], item.get("z", (-1e3, 1e3)))
                    )
                else:
                    raise InvalidInput(
                        f"kind must be 'box', 'urdf_box' or 'cylinder', got {kind!r}"
                    )
            except KeyError as exc:
                raise InvalidInput(
                    f"{where}: keepout {name!r} ({kind}) lacks field {exc.args[0]!r}"
                ) from None
            except InvalidInput as exc:
                raise InvalidInput(f"{where}: keepout {name!r}: {exc}") from None
        try:
            return cls(
                keepouts,
                max_reach,
                clearance,
                terrain,
                axis,
                cfg,
                ground_height=height,
                wire_terrain=source == "wire",
                crane=dict(crane),
            )
        except InvalidInput as exc:
            raise InvalidInput(f"{where}: {exc}") from None

    # -- barrier --------------------------------------------------------------------------
    def barriers(self, tip) -> list[tuple[str, float, np.ndarray]]:
        """(name, h [m], grad h (3,)) per constraint at tip position ``tip`` [m]."""
        p = as_vector(tip, 3, "tip")
        out: list[tuple[str, float, np.ndarray]] = []
        m = self.config.margin
        for k in self.keepouts:
            d, g = k.signed_distance(p)
            out.append((k.name, d - m, g))
        if self.max_reach is not None:
            dxy = p[:2] - np.asarray(self.axis)
            rho = float(np.hypot(dxy[0], dxy[1]))
            er = dxy / rho if rho > 1e-12 else np.zeros(2)
            out.append(("reach", self.max_reach - rho, np.array([-er[0], -er[1], 0.0])))
        if self.ground_clearance is not None:
            s = self.config.terrain_step
            x, y = float(p[0]), float(p[1])
            z0 = float(self.terrain(x, y))
            dzdx = (float(self.terrain(x + s, y)) - float(self.terrain(x - s, y))) / (2 * s)
            dzdy = (float(self.terrain(x, y + s)) - float(self.terrain(x, y - s))) / (2 * s)
            out.append(("ground", p[2] - z0 - self.ground_clearance, np.array([-dzdx, -dzdy, 1.0])))
        return out

    def constraints(self, tip) -> tuple[np.ndarray, np.ndarray]:
        """Linear tip-velocity constraints ``A v <= b`` [m/s] at tip ``tip`` (rows per barrier)."""
        at = self.at(tip)
        return at.A, at.b

    def violations(self, tip) -> list[str]:
        """Names of the constraints the tip breaks now (keep-outs as declared, no margin)."""
        p = as_vector(tip, 3, "tip")
        bad = [k.name for k in self.keepouts if k.signed_distance(p)[0] < 0.0]
        for name, h, _ in self.barriers(p):
            if name in ("reach", "ground") and h < 0.0:
                bad.append(name)
        return bad

    # -- the filter -----------------------------------------------------------------------
    def at(self, tip) -> FenceAt:
        """The fence's constraints frozen at tip position ``tip`` [m]: what a mixer computes
        once per state update (20 Hz), so that each command costs one row check, not the
        barriers (their terrain samples and distances) again."""
        bars = self.barriers(tip)
        names = tuple(n for n, _, _ in bars)
        if not bars:
            return FenceAt(self, names, np.zeros((0, 3)), np.zeros(0))
        A = -np.array([g for _, _, g in bars])
        b = self.config.gamma * np.array([h for _, h, _ in bars])
        return FenceAt(self, names, A, b)

    def filter_velocity(self, v, tip) -> tuple[np.ndarray, tuple[str, ...], bool]:
        """Project tip velocity ``v`` [m/s] onto the admissible set at ``tip`` [m].

        Returns (v*, names of binding constraints, feasible). Exactly ``v`` when it already
        satisfies every constraint; zero when the constraints admit no velocity.
        """
        u = as_vector(v, 3, "v_tip")
        return self.at(tip).filter_velocity(u)

    def filter(self, cmd: TipCommand, tip) -> FenceResult:
        """The command with its tip velocity minimally changed to respect every zone."""
        return self.at(tip).filter(cmd)


def _qp_solver(name: str) -> Callable[..., np.ndarray | None]:
    """``qpsolvers.solve_qp`` bound to backend ``name``, imported now (at start-up, not on the
    first command that needs it: the import takes about a second).

    Raises:
        UnknownName: the backend is not installed.
    """
    import functools

    import qpsolvers

    if name not in qpsolvers.available_solvers:
        raise UnknownName("QP solver", name, qpsolvers.available_solvers)
    return functools.partial(qpsolvers.solve_qp, solver=name)


class FenceAt:
    """A :class:`GeoFence`'s constraints ``A v <= b`` at one tip position (see
    :meth:`GeoFence.at`); the filter itself, identical to the fence's at that position."""

    def __init__(self, fence: GeoFence, names: tuple[str, ...], A: np.ndarray, b: np.ndarray):
        self.fence, self.names, self.A, self.b = fence, names, A, b
        # plain-Python rows for the check every command makes (numpy's overhead on a 3 x 5
        # product is several times the arithmetic)
        self._rows = tuple(
            (float(r[0]), float(r[1]), float(r[2]), float(bi) + fence.config.tolerance)
            for r, bi in zip(A, b)
        )

    def admits(self, u) -> bool:
        """Whether tip velocity ``u`` (3 finite numbers) satisfies every row (within tolerance)."""
        x, y, z = float(u[0]), float(u[1]), float(u[2])
        return all(a0 * x + a1 * y + a2 * z <= bt for a0, a1, a2, bt in self._rows)

    def filter_velocity(self, u: np.ndarray) -> tuple[np.ndarray, tuple[str, ...], bool]:
        """Like :meth:`GeoFence.filter_velocity` at this position; ``u`` a finite (3,) array."""
        if self.admits(u):
            return u, (), True
        A, b = self.A, self.b
        sol = self.fence._solve_qp(2.0 * np.eye(3), -2.0 * u, A, b)
        if sol is None or not np.all(np.isfinite(sol)) or np.any(A @ sol > b + 1e-6):
            return np.zeros(3), self.names, False
        names = tuple(n for n, row, bi in zip(self.names, A, b) if row @ sol >= bi - 1e-6)
        return np.asarray(sol, dtype=float), names, True

    def filter(self, cmd: TipCommand) -> FenceResult:
        """The command with its tip velocity minimally changed to respect every zone."""
        v, active, feasible = self.filter_velocity(cmd.v_tip)
        if not active and feasible:
            return FenceResult(cmd, False)
        out = TipCommand(v_tip=v, rotate=cmd.rotate, grip=cmd.grip)
        return FenceResult(out, True, active, feasible)
