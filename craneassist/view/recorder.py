"""Record episodes of the grasping env as a live 3D view or an ``.rrd`` file.

Example (the episode loop of ``craneassist.rollout.run_episode``)::

    with EpisodeRecorder("runs/episode.rrd", zones="examples/zones.toml") as view:
        obs, info = env.reset(seed=0, options={"pile": 0})
        view.log_reset(env, obs, info)
        while True:
            cmd = policy.act(obs, info)
            obs, reward, terminated, truncated, info = env.step(env.action_from_command(cmd))
            view.log_step(env, obs, info, cmd)
            if terminated or truncated:
                break

The recorder only reads the env (the PyBullet world's joint states, the logs, the
observation and the info); an episode runs exactly as it would without it.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

from craneassist.errors import InvalidInput
from craneassist.kinematics.types import command_from_action
from craneassist.view import geometry as geo
from craneassist.view.scene import Scene, blueprint, blueprint_eye, load_fence
from craneassist.view.sink import GRPC_PORT, WEB_PORT, open_stream

log = logging.getLogger(__name__)


def side_eye(target) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """A camera that sees the crane (at the origin) and a pile at ``target`` from the side:
    (eye, look target) [m]."""
    t = np.asarray(target, dtype=float)[:2]
    mid = 0.55 * t
    d = t / (np.linalg.norm(t) + 1e-9)
    side = np.array([-d[1], d[0]])
    span = max(8.0, float(np.linalg.norm(t)))
    eye = mid + 1.2 * span * side - 0.3 * span * d
    return (float(eye[0]), float(eye[1]), 0.7 * span), (float(mid[0]), float(mid[1]), 0.3)


class EpisodeRecorder:
    """Turns each control tick of a ``MultiLogGraspEnv`` into one scene frame in Rerun.

    Args:
        target: ``"web"`` (serve the web viewer on loopback; its page is :attr:`url`), a
            ``rerun+http://`` URL of a running viewer, or an ``.rrd`` file path.
        zones: a geo-fence zone file (or ``GeoFence``) to draw, or None.
        recording_name: the recording's name in the viewer.
        web_port, grpc_port: ports of a served web viewer (0: any free port).
        eye: (eye, look target) of the 3D view [m]; default: a side view of the first pile.
    """

    def __init__(
        self,
        target: str | Path = "web",
        *,
        zones=None,
        recording_name: str | None = None,
        web_port: int | None = WEB_PORT,
        grpc_port: int | None = GRPC_PORT,
        eye=None,
    ):
        self.fence = load_fence(zones)
        #: (eye, look target) of the 3D view [m], once known
        self.eye = eye
        self.tick = 0  # the next frame's tick
        self.episodes = 0
        self._kin = geo.CraneKinematics()
        self._steps: int | None = None
        self._source: str | None = None
        self._libraries: dict[str, object] = {}
        # the layout is sent once the first pile is known (a side view of it), unless given
        self.rec, self.viewer = open_stream(
            target,
            blueprint(*eye) if eye is not None else None,
            recording_name=recording_name,
            web_port=web_port,
            grpc_port=grpc_port,
        )
        self.scene = Scene(self.rec)
        if self.fence is not None:
            self.scene.log_zones(self.fence)

    @property
    def url(self) -> str | None:
        """The web viewer's page (``target="web"``), else None."""
        return self.viewer.url if self.viewer is not None else None

    def _pile(self, env, info: dict):
        """The episode's ``Pile`` (for its terrain), or None where it cannot be found."""
        pile = getattr(env, "pile", None)
        if pile is not None:
            return pile
        name = getattr(env.config, "pile_library", None)
        if name is None:
            return None
        lib = self._libraries.get(name)
        if lib is None:
            from craneassist.sim.library import load_library

            lib = self._libraries[name] = load_library(name)
        for i in range(len(lib)):
            p = lib[i]
            if p.seed == info.get("pile_seed") and p.n_logs == info.get("n_logs"):
                return p
        return None

    # -- episodes -------------------------------------------------------------------------
    def _start_episode(self, env, info: dict) -> None:
        sc = self.scene
        if self.eye is None:
            self.eye = side_eye(info["target"]) if "target" in info else blueprint_eye()
            self.rec.send_blueprint(blueprint(*self.eye))
        world = env.world
        sc.set_tick(self.tick)
        sc.clear_paths()
        spawned = getattr(world, "pile", None)
        pile = self._pile(env, info)
        tcfg = world.config.terrain
        if spawned is not None and pile is not None:
            sc.log_ground(pile.terrain, spawned.origin, spawned.yaw, tcfg.apron_half, tcfg.colour)
        sc.set_log_colours(_log_greys(world))
        if "target" in info:
            sc.log_target(info["target"])
        sc.event(
            f"episode {self.episodes}: pile seed {info.get('pile_seed')}, "
            f"{info.get('n_logs')} logs, difficulty {info.get('difficulty')}"
        )
        self.episodes += 1
        self._source = None

    def _frame(self, env, obs, info: dict) -> None:
        sc = self.scene
        world = env.world
        st = world.state()
        sc.set_tick(self.tick)
        sc.log_crane(self._kin.joint_link_poses(geo.world_joint_positions(world)))
        lc = world.config.log
        sc.log_logs(st.log_poses, lc.length, lc.thickness, st.logs_in_grapple)
        sc.log_paths(st.tip, st.grapple_pos)
        sc.log_grasp_point(st.grasp_point)
        cam = _camera(env, obs)
        if cam is not None:
            sc.log_camera(cam)
        sc.log_opening(info.get("jaw_open_fraction", 0.0))
        self._steps = int(info.get("steps", 0))
        self.tick += 1

    def log_reset(self, env, obs, info: dict) -> None:
        """The episode's first frame, right after ``env.reset``."""
        env = env.unwrapped
        self._start_episode(env, info)
        self._frame(env, obs, info)

    def log_step(
        self,
        env,
        obs,
        info: dict,
        cmd,
        *,
        source: str = "agent",
        limited: bool = False,
        estop: bool = False,
    ) -> None:
        """One control tick, right after ``env.step``.

        Args:
            env, obs, info: the env and what its ``step`` returned.
            cmd: the ``TipCommand`` that step applied.
            source: who gave it: ``operator``, ``agent``, ``blend`` or ``none``.
            limited: whether the geo-fence changed it.
            estop: whether the e-stop is latched.
        """
        env = env.unwrapped
        steps = int(info.get("steps", 0))
        if self._steps is None or steps <= self._steps:
            self._start_episode(env, info)  # no log_reset for this episode
        sc = self.scene
        sc.set_tick(self.tick)
        sc.log_command(cmd)
        sc.log_status(source, limited, estop)
        sc.log_rewards(info)
        if source != self._source:
            sc.event(f"{source} drives")
            self._source = source
        if "is_success" in info:
            ok = bool(info["is_success"])
            sc.event(
                f"episode {'succeeded' if ok else 'failed'}: {info.get('n_grasped', 0)} logs grasped "
                f"in {steps} steps",
                level="INFO" if ok else "WARN",
            )
        self._frame(env, obs, info)

    def wrap(self, env, source: str = "agent"):
        """``env`` wrapped so that every ``reset`` and ``step`` is recorded here: what a loop
        that drives the env itself (``craneassist.rollout.run_episode``) needs. The wrapper
        passes everything through unchanged."""
        return ViewedEnv(env, self, source)

    # -- lifetime -------------------------------------------------------------------------
    def hold(self, seconds: float | None = None) -> None:
        """Keep a served web viewer up for ``seconds`` (None: until Ctrl-C)."""
        if self.viewer is None:
            return
        end = math.inf if seconds is None else time.monotonic() + float(seconds)
        try:
            while time.monotonic() < end and self.viewer.proc.poll() is None:
                time.sleep(min(0.5, max(0.0, end - time.monotonic())))
        except KeyboardInterrupt:
            pass

    def close(self) -> None:
        """Flush the recording and stop a served viewer (idempotent)."""
        if self.rec is not None:
            self.rec.flush()
            self.rec.disconnect()
            self.rec = None
        if self.viewer is not None:
            self.viewer.close()

    def __enter__(self) -> EpisodeRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ViewedEnv(gym.Wrapper):
    """``env`` with each ``reset`` and ``step`` recorded to ``recorder``; everything passes
    through unchanged. The step's command is recovered from its action as the env does
    (clipped to [-1, 1], ``command_from_action`` at the env's tip speed)."""

    def __init__(self, env, recorder: EpisodeRecorder, source: str = "agent"):
        super().__init__(env)
        self.recorder = recorder
        self.source = source

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.recorder.log_reset(self.env, obs, info)
        return obs, info

    def step(self, action):
        out = self.env.step(action)
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        cmd = command_from_action(a, self.env.unwrapped.config.tip_speed)
        self.recorder.log_step(self.env, out[0], out[4], cmd, source=self.source)
        return out


def _log_greys(world) -> list[float]:
    """Each log's grey level, read from its colour in the PyBullet world."""

    from craneassist.sim.bullet import import_pybullet

    p = import_pybullet()
    out = []
    for b in world.log_ids:
        shapes = p.getVisualShapeData(b, physicsClientId=world.client)
        out.append(float(shapes[0][7][0]) if shapes else 0.5)
    return out


def _camera(env, obs) -> np.ndarray | None:
    """The observation's camera as (2, 64, 64) depth and grey; a missing channel is zero."""
    cam = obs.get("camera") if isinstance(obs, dict) else None
    if cam is None:
        return None
    cam = np.asarray(cam, dtype=np.float32)
    if cam.ndim != 3:
        raise InvalidInput(f"camera observation must be (channels, h, w), got {cam.shape}")
    if cam.shape[0] == 2:
        return cam
    channels = list(getattr(env, "layout", {}).get("channels", ["depth", "grey"]))
    full = np.zeros((2, *cam.shape[1:]), np.float32)
    for k, name in enumerate(channels[: cam.shape[0]]):
        full[0 if name == "depth" else 1] = cam[k]
    return full
