"""The grasping reward and the success test (paper, sec. 2.5).

r = r_target + r_guide + r_energy at every step:

- r_target, on success only: 25 G(x_grasp; 0.5 m) + 1.12 N_logs, with x_grasp the distance from
  the grasp point to the held logs' centre of mass and G(x; sigma) = exp(-0.5 (x / sigma)^2);
- r_guide = r_stage G(tilt; 0.2 rad) / N_steps, r_stage in [0, 3] rising through the grasp
  cycle's stages (:func:`stage_reward`);
- r_energy = -2e-7 * summed actuator power [W].

An episode succeeds when the grapple holds at least one log, its jaws are closed past half
(stage 3), and the held logs have risen ``lift_required`` on average since the reset.
The numbers are :class:`craneassist.sim.config.RewardConfig`'s.
"""

from __future__ import annotations

import math

import numpy as np

from craneassist.kinematics.types import wrap_half_pi
from craneassist.sim.config import RewardConfig


def gaussian(x: float, sigma: float) -> float:
    """G(x; sigma) = exp(-0.5 (x / sigma)^2)."""
    return math.exp(-0.5 * (x / sigma) ** 2)


def target_reward(x_grasp: float, n_logs: int, rc: RewardConfig) -> float:
    """r_target on success: 25 G(x_grasp [m]; 0.5 m) + 1.12 N_logs."""
    return rc.grasp_weight * gaussian(x_grasp, rc.grasp_sigma) + rc.per_log * n_logs


def stage_reward(
    dist: float,
    yaw_err: float,
    open_frac: float,
    held: int,
    lift: float,
    lift_required: float,
    rc: RewardConfig,
) -> tuple[int, float]:
    """(stage, r_stage) of the guide reward, r_stage in [0, 3] rising through the stages.

    Stage 1 (approach): mean of proximity G(dist [m]), yaw alignment G(yaw_err [rad]) and
    opening. Stage 2 (within ``stage2_radius`` of the grasp point): 1 + how far the jaws are
    closed. Stage 3 (closed past half on ``held`` >= 1 logs): 2 + lifted fraction of the
    required height (``lift``, ``lift_required`` [m]).
    """
    if held and open_frac < 0.5:
        return 3, 2.0 + float(np.clip(lift / lift_required, 0.0, 1.0))
    if dist < rc.stage2_radius:
        return 2, 1.0 + (1.0 - open_frac)
    return 1, (gaussian(dist, rc.approach_sigma) + gaussian(yaw_err, rc.yaw_sigma) + open_frac) / 3


def open_fraction(jaw_opening: float, jaw_limit: float) -> float:
    """How far the grapple is open: 0 closed .. 1 fully open (jaw angle / its limit, clipped)."""
    f = jaw_opening / jaw_limit
    return 0.0 if f < 0.0 else (1.0 if f > 1.0 else float(f))


def is_success(n_held: int, stage: int, lift: float, lift_required: float) -> bool:
    """The success test: logs held, stage 3, lifted ``lift`` >= ``lift_required`` [m]."""
    return bool(n_held) and stage == 3 and lift >= lift_required


def reward_terms(
    st,
    target: np.ndarray,
    log_z0: np.ndarray,
    lift_required: float,
    jaw_limit: float,
    n_steps: int,
    rc: RewardConfig,
) -> tuple[dict, bool]:
    """({"r_target", "r_guide", "r_energy", "stage"}, success) of one step.

    Args:
        st: the world's state after the step (:class:`craneassist.sim.world.WorldState`).
        target: target grasp pose (x, y, z [m], yaw [rad]).
        log_z0: each log's height at the reset [m] (the lift is measured from it).
        lift_required: lift needed for success [m].
        jaw_limit: the jaws' opening limit [rad] (fully open).
        n_steps: steps per episode (N_steps of r_guide).
        rc: the reward's numbers.
    """
    held = list(st.logs_in_grapple)
    dist = float(np.linalg.norm(st.grasp_point - target[:3]))
    yaw_err = wrap_half_pi(st.grapple_yaw - target[3])
    open_frac = open_fraction(st.jaw_opening, jaw_limit)
    lift = 0.0
    if held:
        lift = float(np.mean(st.log_poses[held, 2] - log_z0[held]))
    stage, r_stage = stage_reward(dist, yaw_err, open_frac, len(held), lift, lift_required, rc)
    r_guide = r_stage * gaussian(st.grapple_tilt, rc.tilt_sigma) / n_steps
    r_energy = -rc.energy_weight * float(st.power)
    success = is_success(len(held), stage, lift, lift_required)
    r_target = 0.0
    if success:
        com = st.log_poses[held, :3].mean(axis=0)
        x = float(np.linalg.norm(st.grasp_point - com))
        r_target = target_reward(x, len(held), rc)
    terms = {"r_target": r_target, "r_guide": r_guide, "r_energy": r_energy, "stage": stage}
    return terms, success
