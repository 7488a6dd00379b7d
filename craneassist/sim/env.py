"""``craneassist/MultiLogGrasp-v0``: grasp logs from a pile with the virtual camera.

A thin gymnasium layer over :class:`craneassist.sim.world.World` (``env.unwrapped.world``):
the action is a normalised TipCommand passed through the core resolver, the observation is
the paper's (camera 2 x 64 x 64 + 16 scalars), the reward is r_target + r_guide + r_energy.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import replace

import numpy as np

from craneassist._numpy import clip
from craneassist.errors import InvalidInput, require
from craneassist.kinematics.types import (
    TipCommand,
    action_from_command,
    command_from_action,
)
from craneassist.sim.config import EnvConfig, ObservationConfig
from craneassist.sim.observation import (
    N_PRIVILEGED,
    PRIVILEGED_KEY,
    ObservationLayout,
    privileged_inputs,
    state_vector,
    yaw_error,
)
from craneassist.sim.registration import ENV_ID
from craneassist.sim.reward import open_fraction, reward_terms

gym = require("gymnasium", "sim")
spaces = gym.spaces

__all__ = ["ENV_ID", "MultiLogGraspEnv", "make_env", "observation_layout"]
PILE_CACHE_SIZE = 8  # generated piles an env keeps (a few MB each at most)


def observation_layout(obs_cfg: ObservationConfig) -> dict:
    """What a checkpoint must match: camera channels and state size
    (:meth:`ObservationLayout.record` of the variant ``obs_cfg``)."""
    return ObservationLayout.from_config(obs_cfg).record()


class MultiLogGraspEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self, config: EnvConfig | None = None, render_mode: str | None = None, **overrides
    ):
        from craneassist.sim.world import World
        from craneassist.vcam import VirtualCamera

        cfg = config or EnvConfig()
        if overrides:
            cfg = replace(cfg, **overrides)
        if render_mode not in (None, "rgb_array"):
            raise InvalidInput(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = cfg
        self.render_mode = render_mode
        self.world = World(cfg.sim)
        self.camera = VirtualCamera()
        #: names, order and scales of the observation (:mod:`craneassist.sim.observation`)
        self.obs_layout = ObservationLayout.from_config(cfg.obs, self.camera.config.resolution)
        #: what a checkpoint trained on this env records: {"channels": [...], "state": n}
        self.layout = self.obs_layout.record()
        self._channels = self.obs_layout.channel_rows
        obs_spaces: dict[str, spaces.Space] = {}
        if self.obs_layout.camera_shape is not None:
            obs_spaces["camera"] = spaces.Box(0.0, 1.0, self.obs_layout.camera_shape, np.float32)
        c = cfg.obs.clip
        obs_spaces["state"] = spaces.Box(-c, c, (self.obs_layout.n_state,), np.float32)
        self.observation_space = spaces.Dict(obs_spaces)
        self.action_space = spaces.Box(-1.0, 1.0, (5,), np.float32)
        self._library = None
        self._pile = None
        # generated piles by (seed, n_logs): generation is deterministic and costs ~1 s
        # (settling + the stillness check), more than a typical episode; the studies replay
        # one pile many times (noise-eval: every observation x level; perturb: every offset)
        self._pile_cache: OrderedDict[tuple[int, int], object] = OrderedDict()
        self.max_steps = cfg.sim.episode.steps

    # -- helpers ------------------------------------------------------------------------
    def set_difficulty(self, d: float) -> None:
        """The difficulty used when reset() gets none (the curriculum moves it)."""
        d = float(d)
        if not (0.0 <= d <= 1.0):
            raise InvalidInput(f"difficulty must lie in [0, 1], got {d}")
        self.config = replace(self.config, difficulty=d)

    def action_from_command(self, cmd: TipCommand) -> np.ndarray:
        return action_from_command(cmd, self.config.tip_speed)

    def _library_pile(self, index: int):
        from craneassist.sim.library import load_library

        if self._library is None:
            self._library = load_library(self.config.pile_library or "eval")
        n = len(self._library)
        if not (0 <= index < n):
            raise InvalidInput(f"pile index {index} outside the library's 0..{n - 1}")
        return self._library[index]

    def _draw_pile(self, options: dict):
        from craneassist.sim.piles import generate_pile

        rng = self.np_random
        if "pile" in options and options["pile"] is not None:
            return self._library_pile(int(options["pile"]))
        n_logs = options.get("n_logs")
        pc = self.config.sim.pile
        if n_logs is None:
            n_logs = int(rng.integers(pc.min_logs, pc.max_logs + 1))
        if not (isinstance(n_logs, (int, np.integer)) and pc.min_logs <= n_logs <= pc.max_logs):
            raise InvalidInput(
                f"n_logs must be an integer in {pc.min_logs}..{pc.max_logs}, got {n_logs!r}"
            )
        if self.config.pile_library is not None:
            if self._library is None:
                self._library_pile(0)
            idx = (
                [i for i, p in enumerate(self._library) if p.n_logs == n_logs]
                if "n_logs" in options
                else list(range(len(self._library)))
            )
            if not idx:
                raise InvalidInput(f"library {self.config.pile_library!r} has no {n_logs}-log pile")
            return self._library[int(rng.choice(idx))]
        seed = int(rng.integers(0, 2**31 - 1))
        key = (seed, int(n_logs))
        pile = self._pile_cache.get(key)
        if pile is None:
            pile = generate_pile(seed, int(n_logs), self.config.sim)
            self._pile_cache[key] = pile
            while len(self._pile_cache) > PILE_CACHE_SIZE:
                self._pile_cache.popitem(last=False)
        else:
            self._pile_cache.move_to_end(key)
        return pile

    # -- gymnasium API ------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        from craneassist.sim.placement import lift_height, pile_pose

        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"difficulty", "pile", "n_logs", "target_offset"}
        if unknown:
            raise InvalidInput(
                f"unknown reset options {sorted(unknown)}; "
                "known: difficulty, pile, n_logs, target_offset"
            )
        offset = np.zeros(2)
        if options.get("target_offset") is not None:
            # shift the given target grasp position (world frame, metres): the observation's
            # relative position, the guide reward and info["target"] all use the shifted one
            try:
                offset = np.asarray(options["target_offset"], dtype=float)
            except (TypeError, ValueError):
                offset = np.full(1, np.nan)
            if offset.shape != (2,) or not np.all(np.isfinite(offset)):
                raise InvalidInput(
                    f"target_offset must be 2 finite numbers (dx, dy) [m], "
                    f"got {options['target_offset']!r}"
                )
        d = float(options.get("difficulty", self.config.difficulty))
        if not (0.0 <= d <= 1.0):
            raise InvalidInput(f"difficulty must lie in [0, 1], got {d}")
        pile = self._draw_pile(options)
        pose = pile_pose(
            d, self.np_random, self.world.start_tip_xy, self.config.sim, target_xy=pile.target[:2]
        )
        self.world.reset(pile=pile, pile_pose=pose)
        self._pile = pile
        self._pile_pose = np.asarray(pose, dtype=float)
        self.difficulty = d
        self.lift_required = lift_height(d, self.config.sim)
        c, s = math.cos(pose[3]), math.sin(pose[3])
        tx, ty, tz, tyaw = (float(v) for v in pile.target)
        self.target = np.array(
            [
                pose[0] + c * tx - s * ty + offset[0],
                pose[1] + s * tx + c * ty + offset[1],
                pose[2] + tz,
                tyaw + pose[3],
            ]
        )
        self._rot = np.array([[c, s], [-s, c]])  # world -> pile frame
        self.steps = 0
        self.grasp_pose = None
        # the scales of the grapple observations are fixed for the episode: read them once
        self._limits = self.world.limits
        st = self.world.state()
        self._log_z0 = st.log_poses[:, 2].copy()
        obs = self._observation(st)
        return obs, self._info(st, {"r_target": 0.0, "r_guide": 0.0, "r_energy": 0.0, "stage": 1})

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (5,) or not np.all(np.isfinite(a)):
            raise InvalidInput(f"action must be 5 finite numbers, got {action!r}")
        cmd = command_from_action(clip(a, -1.0, 1.0), self.config.tip_speed)
        self.world.apply(cmd)
        st = self.world.step()
        self.steps += 1
        terms, success = self._reward(st)
        reward = terms["r_target"] + terms["r_guide"] + terms["r_energy"]
        truncated = not success and self.steps >= self.max_steps
        info = self._info(st, terms)
        if success or truncated:
            info["is_success"] = bool(success)
        return self._observation(st), float(reward), bool(success), bool(truncated), info

    # -- observation, reward, info ------------------------------------------------------
    def _observation(self, st) -> dict:
        crane = self.world.crane
        state = state_vector(
            st, self.target, self._limits, self.config.obs, (crane.lower, crane.upper)
        )
        obs = {"state": state}
        if self._channels:
            r = st.grapple_pos - self._pile_pose[:3]
            xy = self._rot @ r[:2]
            img = self.camera.render(
                self._pile.reconstruction, (xy[0], xy[1], r[2]), st.grapple_yaw - self._pile_pose[3]
            )
            obs["camera"] = img[self._channels] if len(self._channels) < 2 else img
        return obs

    def _open_fraction(self, st) -> float:
        """How far the grapple is open: 0 closed .. 1 fully open."""
        return open_fraction(st.jaw_opening, self._limits["jaw_opening"])

    def _reward(self, st) -> tuple[dict, bool]:
        terms, success = reward_terms(
            st,
            self.target,
            self._log_z0,
            self.lift_required,
            self._limits["jaw_opening"],
            self.max_steps,
            self.config.reward,
        )
        if terms["stage"] == 3 and self.grasp_pose is None:
            self.grasp_pose = (*st.grapple_pos.tolist(), float(st.grapple_yaw))
        return terms, success

    def _info(self, st, terms: dict) -> dict:
        return {
            **terms,
            "n_grasped": len(st.logs_in_grapple),
            "target": self.target.copy(),
            "grasp_pose": self.grasp_pose,
            "grapple_pos": st.grapple_pos.copy(),
            "grasp_point": st.grasp_point.copy(),
            "grapple_yaw": float(st.grapple_yaw),
            "jaw_opening": float(st.jaw_opening),
            "jaw_open_fraction": self._open_fraction(st),
            "grapple_vel": st.grapple_vel.copy(),
            "head_contact": bool(st.head_contact),
            "log_poses": st.log_poses.copy(),
            "tip": st.tip.copy(),
            "lift_required": self.lift_required,
            "difficulty": self.difficulty,
            "n_logs": self._pile.n_logs,
            "pile_seed": self._pile.seed,
            "steps": self.steps,
        }

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self.world.render_rgb()

    def close(self):
        self.world.close()


def make_env(config: EnvConfig | None = None, **overrides) -> MultiLogGraspEnv:
    """The env without gymnasium's wrappers (what evaluation and the demo use)."""
    return MultiLogGraspEnv(config, **overrides)


class CriticObservation(gym.Wrapper):
    """An env whose observations also hold an asymmetric critic's privileged inputs under
    :data:`~craneassist.sim.observation.PRIVILEGED_KEY`: the
    :func:`~craneassist.sim.observation.privileged_inputs` of the yaw error its ``info`` gives.
    Training only: an agent acts on the observation without them."""

    def __init__(self, env):
        super().__init__(env)
        self.observation_space = spaces.Dict(
            {
                **env.observation_space.spaces,
                PRIVILEGED_KEY: spaces.Box(-1.0, 1.0, (N_PRIVILEGED,), np.float32),
            }
        )

    def _with_critic(self, obs: dict, info: dict) -> dict:
        return {**obs, PRIVILEGED_KEY: privileged_inputs([yaw_error(info)])[0]}

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return self._with_critic(obs, info), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._with_critic(obs, info), reward, terminated, truncated, info
