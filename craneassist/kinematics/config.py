"""Parameters of the Cartesian resolver, and the limits it respects by default."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from craneassist.errors import InvalidInput
from craneassist.kinematics.crane_model import LIMIT_TOLERANCE, CraneModel
from craneassist.kinematics.limits import ConfigurationLimit, Limit, VelocityLimit
from craneassist.kinematics.qp_backends import BackendSettings


@dataclass(frozen=True)
class ResolverConfig:
    """Parameters of :class:`CartesianResolver` (paper values as defaults).

    Attributes:
        dt: Control period [s]: no joint may pass a position limit within it (20 Hz).
        max_joint_speed: Bound on every joint speed [rad/s or m/s] (paper: clipped to ±1).
        weight_floor: Articulation weight at a range limit (paper: 10 %).
        weight_margin: Fraction of each joint's range, from each limit, over which its
            weight falls from 1 to ``weight_floor``.
        singular_value: Smallest singular value of J W^½ [m/rad] below which damping starts.
        damping: λ at an exact singularity [m/rad].
        scale_reward: κ, the reward for achieving the command relative to its joint cost
            (γ = κ (pᵀ W⁻¹ p + ε)); > 1, larger trades joint effort for speed when saturated.
            Not used where the resolver is ``fastest``.
        fastest: Where a command cannot be met, True gives the largest fraction s of it the
            limits allow and, of the motions at that s, the one of least joint cost (the
            limit κ -> ∞, solved lexicographically: :func:`.qp.solve_plane_fastest`);
            False trades speed against joint cost with the finite κ ``scale_reward``.
            ``None`` (default): True for a resolver with a hydraulic model, False without
            (the plain resolver's answers, which the shipped agent was trained on).
        scale_cost: ε, curvature on s [(rad/s)²] (keeps the QP strictly convex).
        limit_tolerance: Accepted drift of q past a limit [rad or m]; beyond it the
            configuration is rejected.
        limit_margin: Distance kept from a limit when bounding the step [rad or m]; covers
            floating-point rounding of q + q̇ dt.
        solver_settings: Tolerances of the iterative backends.
    """

    dt: float = 0.05
    max_joint_speed: float = 1.0
    weight_floor: float = 0.1
    weight_margin: float = 0.15
    singular_value: float = 0.05
    damping: float = 0.05
    scale_reward: float = 10.0
    scale_cost: float = 1e-3
    limit_tolerance: float = LIMIT_TOLERANCE
    limit_margin: float = 1e-10
    fastest: bool | None = None
    solver_settings: BackendSettings = field(default_factory=BackendSettings)

    def __post_init__(self) -> None:
        for name in ("dt", "max_joint_speed", "weight_margin", "scale_reward", "scale_cost"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidInput(f"ResolverConfig.{name} must be a positive number, got {v!r}")
        if self.scale_reward <= 1.0:
            raise InvalidInput(
                f"ResolverConfig.scale_reward must exceed 1, got {self.scale_reward!r}"
            )
        if not (self.fastest is None or isinstance(self.fastest, bool)):
            raise InvalidInput(
                f"ResolverConfig.fastest must be True, False or None, got {self.fastest!r}"
            )
        if not 0.0 < self.weight_floor <= 1.0:
            raise InvalidInput(
                f"ResolverConfig.weight_floor must be in (0, 1], got {self.weight_floor!r}"
            )
        for name in ("singular_value", "damping", "limit_tolerance", "limit_margin"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InvalidInput(f"ResolverConfig.{name} must be a number >= 0, got {v!r}")


def default_limits(crane: CraneModel, config: ResolverConfig) -> tuple[Limit, ...]:
    """The position limits (with the articulation weights) and the speed limits of ``crane``:
    ``config.max_joint_speed``, or a joint's URDF velocity limit where that is lower."""
    cap = config.max_joint_speed
    vmax = [
        min(cap, v) if (math.isfinite(v) and v > 0) else cap for v in crane.max_velocity.tolist()
    ]
    return (
        ConfigurationLimit(
            crane.lower.tolist(),
            crane.upper.tolist(),
            margin=config.limit_margin,
            weight_floor=config.weight_floor,
            weight_margin=config.weight_margin,
        ),
        VelocityLimit(vmax),
    )
