"""Log piles: generate (drop and settle in a private client), target selection, spawn.

A :class:`Pile` lives in its *pile frame*: the terrain patch centred at the origin, the
patch rim (and the apron around it) at z = 0. :func:`generate_pile` builds it in its own
DIRECT client: terrain, 2-5 logs stacked vertically with horizontal offsets
~ N(0, ``offset_std``) and yaw ~ N(0, ``yaw_std``), dropped and stepped at the world's
physics rate until the mean log speed stays below ``settle_speed`` for ``settle_hold``
seconds; a pile not settled within ``settle_time`` is discarded and redrawn from the same
random stream (the count is kept in ``Pile.discards``). A settled pile is then spawned
into a fresh client, as the world will do, and must stay still there for
``verify_time`` (:func:`verify_pile`), or it is discarded too: PyBullet's contacts
re-forming without their warm start make some settled piles creep. The top-down reconstruction is
captured once in that client, before any crane exists.

:func:`spawn_pile` puts a stored pile rigidly into any client at a world pose, with no
settling: terrain, apron and logs keep their relative poses exactly.

The target log is chosen by :func:`craneassist.sim.pile_geometry.select_target`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from craneassist.errors import CraneAssistError, InvalidInput
from craneassist.sim.bullet import import_pybullet
from craneassist.sim.config import PileConfig, SimConfig, TerrainConfig
from craneassist.sim.logs import create_log
from craneassist.sim.machine import configure_physics
from craneassist.sim.pile_geometry import pile_to_world, select_target, target_pose, wrap_log_yaw
from craneassist.sim.terrain import (
    Terrain,
    create_apron_body,
    create_terrain_body,
    generate_terrain,
)
from craneassist.vcam.reconstruction import Reconstruction


class PileNotSettled(CraneAssistError):
    """Every draw of a pile kept moving past the settle time (raise ``max_redraws``)."""


@dataclass(frozen=True)
class Pile:
    """A settled pile in its pile frame (see the module docstring).

    Attributes:
        seed: the seed :func:`generate_pile` drew it from.
        n_logs: number of logs.
        terrain: the heightfield patch under it (heights [m], size [m]).
        log_poses: (n, 7) settled poses: centre xyz [m] + quaternion xyzw.
        greys: (n,) grey level of each log in [0, 1].
        target: (4,) target grasp pose (x, y, z [m], yaw [rad] in [-pi/2, pi/2)).
        target_index: index of the target log in ``log_poses``.
        reconstruction: the top-down RGB-D map captured once, or None.
        settle_time: time the accepted draw took to settle [s] (start of the still window).
        discards: draws discarded (not settled in time, or not still when respawned)
            before this one.
    """

    seed: int
    n_logs: int
    terrain: Terrain
    log_poses: np.ndarray
    greys: np.ndarray
    target: np.ndarray
    target_index: int
    reconstruction: Reconstruction | None = None
    settle_time: float = float("nan")
    discards: int = 0

    def __post_init__(self) -> None:
        poses = np.asarray(self.log_poses, dtype=np.float64)
        greys = np.asarray(self.greys, dtype=np.float64)
        target = np.asarray(self.target, dtype=np.float64)
        n = int(self.n_logs)
        if n < 1:
            raise InvalidInput(f"a pile needs at least one log, got n_logs={n}")
        if poses.shape != (n, 7):
            raise InvalidInput(
                f"log_poses must be ({n}, 7) (xyz + quaternion xyzw), got {poses.shape}"
            )
        if greys.shape != (n,):
            raise InvalidInput(f"greys must be ({n},), got {greys.shape}")
        if target.shape != (4,):
            raise InvalidInput(f"target must be (x, y, z, yaw), got shape {target.shape}")
        if not (
            np.all(np.isfinite(poses))
            and np.all(np.isfinite(greys))
            and np.all(np.isfinite(target))
        ):
            raise InvalidInput("pile poses, greys and target must be finite")
        if not 0 <= int(self.target_index) < n:
            raise InvalidInput(f"target_index {self.target_index} is not a log index of {n} logs")
        norms = np.linalg.norm(poses[:, 3:], axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-6):
            raise InvalidInput("log quaternions must be unit quaternions (xyzw)")
        for name, arr in (("log_poses", poses), ("greys", greys), ("target", target)):
            arr = arr.copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "n_logs", n)
        object.__setattr__(self, "seed", int(self.seed))
        object.__setattr__(self, "target_index", int(self.target_index))


@dataclass(frozen=True)
class SpawnedPile:
    """A pile placed in a client by :func:`spawn_pile`.

    Attributes:
        terrain_id: the heightfield body.
        log_ids: the log bodies, in the order of ``Pile.log_poses``.
        apron_id: the flat ground around the patch, or None when not created.
        origin: world position of the pile frame [m]; yaw: its turn about z [rad].
        target: (4,) the target pose in the world (x, y, z [m], yaw [rad] in [-pi/2, pi/2)).
        target_id: body id of the target log.
        ground_min_z: world height of the lowest point of the terrain patch [m] (any
            other ground, e.g. a plane, must lie below it or it cuts into the patch).
    """

    terrain_id: int
    log_ids: tuple[int, ...]
    apron_id: int | None
    origin: tuple[float, float, float]
    yaw: float
    target: np.ndarray = field(repr=False)
    target_id: int = -1
    ground_min_z: float = float("nan")

    @property
    def body_ids(self) -> tuple[int, ...]:
        """Every body of the pile (terrain, apron if any, logs)."""
        ids = [self.terrain_id] + ([self.apron_id] if self.apron_id is not None else [])
        return tuple(ids) + self.log_ids


# --- generation ---------------------------------------------------------------------


def mean_log_speed(p, client: int, log_ids: tuple[int, ...] | list[int]) -> float:
    """Mean linear speed of the logs' centres [m/s]."""
    return float(
        np.mean([np.linalg.norm(p.getBaseVelocity(i, physicsClientId=client)[0]) for i in log_ids])
    )


def settle(
    p, client: int, log_ids: list[int] | tuple[int, ...], cfg: PileConfig, physics_hz: float
) -> float | None:
    """Step until the mean log speed stays below ``cfg.settle_speed`` for ``cfg.settle_hold``.

    Returns:
        the time [s] at which the still window began, or None if it did not complete
        within ``cfg.settle_time``.
    """
    dt = 1.0 / physics_hz
    n_max = int(round(cfg.settle_time / dt))
    n_hold = max(1, int(round(cfg.settle_hold / dt)))
    still_since = None
    for k in range(1, n_max + 1):
        p.stepSimulation(physicsClientId=client)
        if mean_log_speed(p, client, log_ids) < cfg.settle_speed:
            if still_since is None:
                still_since = k
            if k - still_since + 1 >= n_hold:
                return still_since * dt
        else:
            still_since = None
    return None


def stillness(
    p, client: int, log_ids, duration: float, physics_hz: float, window: float = 0.5
) -> tuple[np.ndarray, float]:
    """Step ``duration`` [s]; return the mean log speed averaged over each ``window`` [s]
    ((k,) [m/s]) and the largest displacement of any log centre [m]."""
    n = int(round(duration * physics_hz))
    w = max(1, int(round(window * physics_hz)))
    start = np.array(
        [p.getBasePositionAndOrientation(i, physicsClientId=client)[0] for i in log_ids]
    )
    speeds = np.empty(n)
    for k in range(n):
        p.stepSimulation(physicsClientId=client)
        speeds[k] = mean_log_speed(p, client, log_ids)
    end = np.array([p.getBasePositionAndOrientation(i, physicsClientId=client)[0] for i in log_ids])
    k = n // w
    windows = speeds[: k * w].reshape(k, w).mean(axis=1) if k else speeds[:1]
    return windows, float(np.linalg.norm(end - start, axis=1).max())


def is_still(windows: np.ndarray, drift: float, cfg: PileConfig) -> bool:
    """The verification rule: the mean log speed averaged over the whole run below
    ``settle_speed`` and no log drifting ``verify_drift`` or more. (Single 0.5 s windows
    can exceed it: PyBullet's contacts re-form and jitter without their warm start.)"""
    return bool(np.mean(windows) < cfg.settle_speed and drift < cfg.verify_drift)


def verify_pile(pile: Pile, cfg: SimConfig | None = None) -> bool:
    """Spawn ``pile`` into a fresh client at the origin and check :func:`is_still` over
    ``verify_time``."""
    p = import_pybullet()

    sim = cfg or SimConfig()
    client = p.connect(p.DIRECT)
    try:
        configure_physics(p, client, sim.machine)
        sp = spawn_pile(p, client, pile, cfg=sim)
        windows, drift = stillness(
            p, client, sp.log_ids, sim.pile.verify_time, sim.machine.physics_hz
        )
        return is_still(windows, drift, sim.pile)
    finally:
        p.disconnect(physicsClientId=client)


def _draw_logs(rng: np.random.Generator, n: int, terrain: Terrain, sim: SimConfig):
    pc, lc = sim.pile, sim.log
    offsets = rng.normal(0.0, pc.offset_std, size=(n, 2))
    yaws = rng.normal(0.0, pc.yaw_std, size=n)
    greys = np.clip(lc.grey * (1.0 + lc.grey_variation * rng.standard_normal(n)), 0.0, 1.0)
    r = lc.thickness / np.sqrt(2)
    base = max(float(terrain.heights.max()), 0.0) + r + pc.drop_gap
    z = base + np.arange(n) * (2 * r + pc.drop_gap)
    pos = np.column_stack([offsets, z])
    quats = np.column_stack([np.zeros(n), np.zeros(n), np.sin(yaws / 2), np.cos(yaws / 2)])
    return pos, quats, greys


def generate_pile(
    seed: int,
    n_logs: int | None = None,
    cfg: SimConfig | None = None,
    capture: bool = True,
) -> Pile:
    """Generate one settled pile, deterministically from ``seed``.

    Args:
        seed: any non-negative integer; the whole pile (terrain, logs, redraws) is drawn
            from ``numpy.random.default_rng(seed)``.
        n_logs: number of logs; None draws it uniformly in [min_logs, max_logs].
        cfg: the simulator config (terrain, log, pile, machine physics rate).
        capture: capture the top-down reconstruction (needs ``craneassist.sim.capture``).

    Raises:
        InvalidInput: a negative seed or an n_logs below 1.
        PileNotSettled: no draw settled in ``max_redraws + 1`` tries.
    """
    p = import_pybullet()

    sim = cfg or SimConfig()
    pc = sim.pile
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidInput(f"pile seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    if n_logs is None:
        n_logs = int(rng.integers(pc.min_logs, pc.max_logs + 1))
    if not isinstance(n_logs, (int, np.integer)) or n_logs < 1:
        raise InvalidInput(f"n_logs must be a positive integer, got {n_logs!r}")
    n_logs = int(n_logs)
    for attempt in range(pc.max_redraws + 1):
        terrain = generate_terrain(rng, sim.terrain)
        pos, quats, greys = _draw_logs(rng, n_logs, terrain, sim)
        client = p.connect(p.DIRECT)
        try:
            configure_physics(p, client, sim.machine)
            _build_ground(p, client, terrain, sim.terrain, (0.0, 0.0, 0.0), 0.0, apron=True)
            ids = [
                create_log(p, client, pos[k], quats[k], float(greys[k]), sim.log)
                for k in range(n_logs)
            ]
            t_settle = settle(p, client, ids, pc, sim.machine.physics_hz)
            if t_settle is None:
                continue
            poses = np.array(
                [
                    np.concatenate(p.getBasePositionAndOrientation(i, physicsClientId=client))
                    for i in ids
                ]
            )
            index = select_target(poses, sim.log)
            if index < 0:  # every log occluded (a woven pile): redraw too
                continue
            if pc.verify_time > 0:
                trial = Pile(
                    int(seed), n_logs, terrain, poses, greys, target_pose(poses, index), index
                )
                if not verify_pile(trial, sim):
                    continue
            recon = None
            if capture:
                from craneassist.sim.capture import capture_reconstruction

                recon = capture_reconstruction(
                    p, client, (0.0, 0.0), pc.capture_size, pc.capture_resolution
                )
            return Pile(
                seed=int(seed),
                n_logs=n_logs,
                terrain=terrain,
                log_poses=poses,
                greys=greys,
                target=target_pose(poses, index),
                target_index=index,
                reconstruction=recon,
                settle_time=float(t_settle),
                discards=attempt,
            )
        finally:
            p.disconnect(physicsClientId=client)
    raise PileNotSettled(
        f"pile seed {seed} ({n_logs} logs) did not settle below {pc.settle_speed} m/s within "
        f"{pc.settle_time} s in {pc.max_redraws + 1} draws"
    )


# --- spawning -----------------------------------------------------------------------


def _build_ground(
    p, client: int, terrain: Terrain, tc: TerrainConfig, origin, yaw: float, apron: bool
) -> tuple[int, int | None]:
    tid = create_terrain_body(
        p, client, terrain, tc.colour, tc.lateral_friction, tc.rolling_friction, origin, yaw
    )
    aid = None
    if apron:
        aid = create_apron_body(
            p,
            client,
            terrain.size,
            tc.apron_half,
            tc.colour,
            tc.lateral_friction,
            tc.rolling_friction,
            tc.apron_thickness,
            origin,
            yaw,
        )
    return tid, aid


def _check_pose(origin, yaw) -> tuple[tuple[float, float, float], float]:
    try:
        o = tuple(float(v) for v in origin)
        yw = float(yaw)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(
            f"origin must be 3 numbers and yaw a number, got {origin!r}, {yaw!r}"
        ) from exc
    if len(o) != 3 or not (np.all(np.isfinite(o)) and np.isfinite(yw)):
        raise InvalidInput(
            f"origin must be 3 finite numbers [m] and yaw finite [rad], got {origin!r}, {yaw!r}"
        )
    return o, yw  # type: ignore[return-value]


def spawn_pile(
    p,
    client: int,
    pile: Pile,
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    yaw: float = 0.0,
    apron: bool = True,
    cfg: SimConfig | None = None,
) -> SpawnedPile:
    """Place a stored pile rigidly in ``client`` with its pile frame at ``origin``, ``yaw``.

    No settling: terrain, apron and logs are created at their stored relative poses with
    zero velocity (a few ms). The logs stay still if the client has the physics the pile
    settled under (:func:`configure_physics`: gravity, time step and contact solver).

    Args:
        p: the ``pybullet`` module; client: physics client id.
        origin: world position of the pile frame [m] (the patch centre at rim height).
        yaw: turn of the pile frame about the world z axis [rad].
        apron: also create the flat ground around the patch (see ``terrain``).
        cfg: colours, friction and log dimensions (defaults: the paper's).

    Raises:
        InvalidInput: a non-finite or misshapen origin or yaw.
    """
    sim = cfg or SimConfig()
    o, yw = _check_pose(origin, yaw)
    tid, aid = _build_ground(p, client, pile.terrain, sim.terrain, o, yw, apron)
    world = pile_to_world(pile.log_poses, o, yw)
    ids = tuple(
        create_log(p, client, world[k, :3], world[k, 3:], float(pile.greys[k]), sim.log)
        for k in range(pile.n_logs)
    )
    t = pile.target
    c, s = np.cos(yw), np.sin(yw)
    target = np.array(
        [
            o[0] + c * t[0] - s * t[1],
            o[1] + s * t[0] + c * t[1],
            o[2] + t[2],
            wrap_log_yaw(t[3] + yw),
        ]
    )
    zmin = o[2] + min(0.0, float(pile.terrain.heights.min()))
    return SpawnedPile(tid, ids, aid, o, yw, target, ids[pile.target_index], zmin)


def remove_pile(p, client: int, spawned: SpawnedPile) -> None:
    """Remove every body of a spawned pile from ``client``."""
    for b in spawned.body_ids:
        p.removeBody(b, physicsClientId=client)
