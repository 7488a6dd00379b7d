"""Use craneassist's resolver inside your own crane control loop.

Your software owns the loop and the crane; craneassist only turns a desired crane-tip
velocity into joint velocity targets each tick. Here the "crane" is a plain integrator
of q, and the tip is driven to a goal by a proportional law on the tip position. With
``--hydraulics`` the resolver also respects the crane's cylinder speeds and pump flow
(docs/hydraulics.md): where a command needs more oil than the pump gives, the tip slows
down along its path.

    python examples/resolver_in_your_loop.py [--urdf PATH] [--goal X Y Z] [--hydraulics [TOML]]
"""

from __future__ import annotations

import argparse

import numpy as np

import craneassist as ca
from craneassist.kinematics import HydraulicModel, JointRoles, bundled_urdf


def drive_to(
    goal,
    urdf=None,
    roles: JointRoles | None = None,
    seconds: float = 30.0,
    gain: float = 1.0,
    max_speed: float = 0.8,
    hydraulics: str | None = None,
    flows: list[float] | None = None,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Drive the tip to ``goal`` [m]; returns (final q, final tip position, ticks used).

    ``hydraulics``: ``"default"`` (the bundled crane's) or a TOML file describing the
    crane's hydraulics; ``flows``, if given, receives each tick's pump flow [L/min].
    """
    # 1. Your crane's URDF and which of its joints play slew, main/outer boom, telescope.
    crane = ca.CraneModel.from_urdf(urdf or bundled_urdf(), roles or JointRoles())
    config = ca.ResolverConfig(dt=0.05)  # your control period
    # 1b. Optionally its hydraulics: cylinders, slew motor, pump.
    hyd = None
    if hydraulics == "default":
        hyd = HydraulicModel.default()
    elif hydraulics is not None:
        hyd = HydraulicModel.from_file(hydraulics, crane)
    resolver = ca.CartesianResolver(crane, config=config, hydraulics=hyd)
    q = crane.neutral()  # in your loop: read from the crane's joint sensors
    goal = np.asarray(goal, dtype=float)
    for tick in range(int(seconds / config.dt)):
        tip = crane.tip_position(q)
        error = goal - tip
        if np.linalg.norm(error) < 1e-3:
            return q, tip, tick
        v = gain * error
        speed = np.linalg.norm(v)
        if speed > max_speed:
            v *= max_speed / speed
        # 2. One call per tick: joint velocity targets within speed and position limits.
        res = resolver.solve(q, v)
        if flows is not None and res.flow is not None:
            flows.append(res.flow)
        # 3. Send res.qdot to the crane's valves; here we integrate it.
        q = q + res.qdot * config.dt
    return q, crane.tip_position(q), int(seconds / config.dt)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--urdf", default=None, help="crane URDF (default: the bundled crane)")
    ap.add_argument(
        "--goal",
        type=float,
        nargs=3,
        default=(4.0, 3.0, 1.0),
        metavar=("X", "Y", "Z"),
        help="where to drive the tip [m]",
    )
    ap.add_argument(
        "--hydraulics",
        nargs="?",
        const="default",
        default=None,
        metavar="TOML",
        help="respect the hydraulics (the bundled crane's, or those in TOML)",
    )
    args = ap.parse_args(argv)
    flows: list[float] = []
    q, tip, ticks = drive_to(args.goal, args.urdf, hydraulics=args.hydraulics, flows=flows)
    err = float(np.linalg.norm(tip - np.asarray(args.goal)))
    print(f"tip {np.round(tip, 4).tolist()} after {ticks} ticks, {err * 1000:.1f} mm from the goal")
    print(f"joints {np.round(q, 4).tolist()}")
    if flows:
        print(f"pump flow: peak {max(flows):.1f} L/min")
    return 0 if err < 1e-2 else 1


if __name__ == "__main__":
    raise SystemExit(main())
