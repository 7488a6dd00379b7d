"""One episode of a policy in the grasping env, and the episodes of an evaluation.

An evaluation's episode ``i`` is fixed by the run seed and ``i`` alone, on a pile library
by the library too (:func:`episode_specs`), so its record does not depend on how many worker
processes run the episodes. :func:`run_episode` is the episode loop of ``craneassist eval``,
training, its stage evaluations, the studies, the demo and its recordings.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from craneassist.errors import InvalidInput, UnknownName
from craneassist.rollout.pool import WorkerPool

#: the fields of every episode record (``run_episode``'s result, a line of episodes.jsonl)
EPISODE_KEYS = (
    "episode",
    "pile_seed",
    "n_logs",
    "success",
    "n_grasped",
    "return",
    "r_target",
    "r_guide",
    "r_energy",
    "target_xy",
    "grasp_xy",
    "steps",
)

#: ``recorder(obs, action, info)``: called before each step with the observation the policy
#: read, the env action it chose and the info of that observation
Recorder = Callable[[Any, np.ndarray, dict], None]


@dataclass(frozen=True)
class EpisodeSpec:
    """What defines one evaluation episode (derived from the run seed and its index).

    The env is reset with seed ``pile_seed`` and options ``difficulty`` and either ``pile``
    (a pile library's index: the pile, its seed and size are the library's) or ``n_logs``
    (logs in a fresh pile); with neither, the env chooses the pile from its seed.
    """

    episode: int
    pile_seed: int
    n_logs: int | None
    difficulty: float
    pile: int | None = None


def parse_logs(text: str) -> tuple[int, int]:
    """Pile sizes from text: ``"2-5"`` -> (2, 5); ``"3"`` -> (3, 3); within 2-5 logs."""
    try:
        parts = [int(p) for p in str(text).split("-")]
    except ValueError as exc:
        raise InvalidInput(f"--logs must look like 3 or 2-5, got {text!r}") from exc
    lo, hi = (parts[0], parts[0]) if len(parts) == 1 else (parts[0], parts[-1])
    if len(parts) > 2 or not (2 <= lo <= hi <= 5):
        raise InvalidInput(f"--logs must be within 2-5 with low <= high, got {text!r}")
    return lo, hi


def logs_range(text: str) -> tuple[int, int]:
    """:func:`parse_logs` as an ``argparse`` type (bad text exits 2 naming the option)."""
    import argparse

    try:
        return parse_logs(text)
    except InvalidInput as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--logs ")) from None


#: the action's parts, in its order: tip velocity x, y, z, rotator, grip
ACTION_PARTS = "xyzrg"
#: mixed into the seed of an episode's action noise
NOISE_STREAM = 0x4E015E


@dataclass(frozen=True)
class ActionNoise:
    """Independent Gaussian noise of std ``sigma`` (in units of full scale) added every tick
    to the parts ``parts`` of the normalised action (letters of :data:`ACTION_PARTS`), the
    result clipped to [-1, 1]: how a policy's grasps survive perturbed commands. The noise
    of episode ``i`` is drawn from its pile seed and ``i`` alone, so results do not depend
    on the workers."""

    sigma: float
    parts: str = ACTION_PARTS

    def __post_init__(self) -> None:
        if not (math.isfinite(self.sigma) and self.sigma >= 0.0):
            raise InvalidInput(f"action noise sigma must be a number >= 0, got {self.sigma!r}")
        if not self.parts or set(self.parts) - set(ACTION_PARTS):
            raise InvalidInput(
                f"action noise parts must be letters of {ACTION_PARTS!r} "
                "(tip x, y, z, rotator, grip), e.g. 'z' or 'xy', "
                f"got {self.parts!r}"
            )

    def mask(self) -> np.ndarray:
        return np.array([c in self.parts for c in ACTION_PARTS], dtype=np.float64)

    def rng(self, spec: EpisodeSpec) -> np.random.Generator:
        return np.random.default_rng([NOISE_STREAM, int(spec.pile_seed), int(spec.episode)])

    def apply(self, action, rng: np.random.Generator, mask: np.ndarray) -> np.ndarray:
        """``action`` (5,) with this tick's noise on the chosen parts, clipped to [-1, 1];
        the other parts are returned exactly as given."""
        a = np.asarray(action, dtype=np.float64)
        noisy = np.clip(a + rng.normal(0.0, self.sigma, a.shape), -1.0, 1.0)
        return np.where(mask > 0, noisy, a).astype(np.float32)

    def record(self) -> dict:
        return {"sigma": float(self.sigma), "parts": self.parts}


def parse_action_parts(text: str) -> str:
    """argparse type: letters of :data:`ACTION_PARTS` (the action parts to perturb)."""
    try:
        return ActionNoise(0.0, text.strip()).parts
    except InvalidInput as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


#: mixed into the seed of a library evaluation's episodes (the library's pile seeds follow)
LIBRARY_STREAM = 0x4C1B


def episode_specs(
    n: int,
    seed: int,
    logs: tuple[int, int],
    difficulty: float,
    library: str | Path | None = None,
    *,
    library_placements: bool = False,
) -> list[EpisodeSpec]:
    """Episode ``i``'s pile seed and size, from ``seed`` alone (independent of workers).

    With ``library`` (a pile library path, or ``"train"`` / ``"eval"``), episode ``i`` runs on
    the library's pile ``i`` (``pile=i``; ``n_logs`` is that pile's size); its reset seed
    draws where the pile lies (the target position and yaw, see
    :func:`craneassist.sim.placement.pile_pose`). That seed comes from ``seed`` alone, or,
    with ``library_placements``, from ``seed`` combined with the library's pile seeds: then two
    libraries evaluated with the same ``seed`` share no placements, and one library evaluated
    twice with it gets the same ones. Raises InvalidInput for ``n`` < 1, a difficulty outside
    [0, 1], more episodes than the library has piles, or ``library_placements`` without a
    library.
    """
    if n < 1:
        raise InvalidInput(f"--episodes must be >= 1, got {n}")
    if not (0.0 <= difficulty <= 1.0):
        raise InvalidInput(f"--difficulty must lie in [0, 1], got {difficulty}")
    if library is not None:
        from craneassist.sim.library import load_library

        lib = load_library(library)
        if n > len(lib):
            raise InvalidInput(f"--episodes {n} exceeds the {len(lib)} piles of library {library}")
        entropy = [int(seed), LIBRARY_STREAM, *(int(p.seed) for p in lib)]
        ss = np.random.SeedSequence(entropy if library_placements else seed)
        return [
            EpisodeSpec(
                i,
                int(np.random.default_rng(child).integers(0, 2**31 - 1)),
                int(lib[i].n_logs),
                float(difficulty),
                pile=i,
            )
            for i, child in enumerate(ss.spawn(n))
        ]
    if library_placements:
        raise InvalidInput("--library-placements needs --library")
    ss = np.random.SeedSequence(seed)
    out = []
    for i, child in enumerate(ss.spawn(n)):
        rng = np.random.default_rng(child)
        pile_seed = int(rng.integers(0, 2**31 - 1))
        n_logs = int(rng.integers(logs[0], logs[1] + 1))
        out.append(EpisodeSpec(i, pile_seed, n_logs, float(difficulty)))
    return out


def run_episode(
    env,
    policy,
    spec: EpisodeSpec,
    recorder: Recorder | None = None,
    noise: ActionNoise | None = None,
) -> dict:
    """One episode of ``policy`` in ``env``; returns its record (the keys of EPISODE_KEYS).

    Each tick the env steps with ``policy.action(obs, info)`` where the policy has such a
    method (a normalised action array, used exactly as given), else with
    ``env.unwrapped.action_from_command(policy.act(obs, info))``. Returns and reward terms
    are rounded to 1e-6, positions [m] to 1e-4. With ``noise``, the env steps with the
    action perturbed by :class:`ActionNoise` (the recorder sees the policy's own action).
    """
    options: dict[str, Any] = {"difficulty": spec.difficulty}
    if spec.pile is not None:
        options["pile"] = spec.pile
    elif spec.n_logs is not None:
        options["n_logs"] = spec.n_logs
    obs, info = env.reset(seed=spec.pile_seed, options=options)
    policy.reset()
    direct = getattr(policy, "action", None)
    direct = direct if callable(direct) else None
    from_command = env.unwrapped.action_from_command
    total = {"return": 0.0, "r_target": 0.0, "r_guide": 0.0, "r_energy": 0.0}
    steps = 0
    if noise is not None:
        noise_rng, noise_mask = noise.rng(spec), noise.mask()
    while True:
        if direct is not None:
            action = direct(obs, info)
        else:
            action = from_command(policy.act(obs, info))
        if recorder is not None:
            recorder(obs, action, info)
        if noise is not None:
            action = noise.apply(action, noise_rng, noise_mask)
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        total["return"] += float(reward)
        for k in ("r_target", "r_guide", "r_energy"):
            total[k] += float(info[k])
        if terminated or truncated:
            break
    grasp = info.get("grasp_pose")
    target = info["target"]
    return {
        "episode": spec.episode,
        "pile_seed": int(info["pile_seed"]),
        "n_logs": int(info["n_logs"]),
        "success": bool(info.get("is_success", False)),
        "n_grasped": int(info.get("n_grasped", 0)),
        **{k: round(v, 6) for k, v in total.items()},
        "target_xy": [round(float(target[0]), 4), round(float(target[1]), 4)],
        "grasp_xy": None
        if grasp is None
        else [round(float(grasp[0]), 4), round(float(grasp[1]), 4)],
        "steps": steps,
    }


def check_policy(policy_name: str) -> None:
    """Refuse a policy name that :func:`craneassist.policies.load` would refuse, without
    loading it: an unknown name (:class:`UnknownName`), a checkpoint path that is missing or
    not a checkpoint (:class:`InvalidInput`). Takes well under a second."""
    from importlib.metadata import entry_points

    from craneassist.policies.registry import CHECKPOINT_SUFFIXES, ENTRY_POINT_GROUP, available

    key = str(policy_name)
    path = Path(key)
    if key in available():
        return
    if "+" in key and not path.exists():
        for part in key.split("+"):
            check_policy(part)
        return
    if path.suffix in CHECKPOINT_SUFFIXES or path.exists():
        if not path.is_file():
            raise InvalidInput(f"checkpoint not found: {path}")
        from craneassist.policies.ppo import require_layout

        require_layout(path)  # InvalidInput unless a zip with craneassist's layout record
        return
    if key not in {ep.name for ep in entry_points(group=ENTRY_POINT_GROUP)}:
        raise UnknownName("policy", key, available(), hint="Or pass a checkpoint path (*.zip).")


def load_for_env(policy_name: str, env):
    """``load(policy_name)``; a checkpoint is checked against ``env``'s observation layout
    (so an ablation variant's checkpoint loads into that variant's env)."""
    from craneassist.policies import load
    from craneassist.policies.registry import CHECKPOINT_SUFFIXES

    if Path(str(policy_name)).suffix in CHECKPOINT_SUFFIXES:
        return load(policy_name, expect_layout=env.unwrapped.layout)
    return load(policy_name)


@dataclass
class PolicyEnv:
    """A worker's state: one env (``make_env(**env_kwargs)``), one policy loaded for it and
    the action noise its episodes run with (None: none)."""

    env: Any
    policy: Any
    noise: ActionNoise | None = None

    @classmethod
    def build(
        cls, policy_name: str | None, env_kwargs: dict | None, noise: ActionNoise | None = None
    ) -> PolicyEnv:
        """Either part may be left out (None): a task that needs no env or no policy."""
        env = None
        if env_kwargs is not None:
            from craneassist.sim.env import make_env

            env = make_env(**env_kwargs)
        policy = None
        if policy_name is not None:
            if env is None:
                from craneassist.policies import load

                policy = load(policy_name)
            else:
                policy = load_for_env(policy_name, env)
        return cls(env, policy, noise)

    def close(self) -> None:
        if self.env is not None:
            self.env.close()


def _episode_task(state: PolicyEnv, spec: EpisodeSpec) -> dict:
    return run_episode(state.env, state.policy, spec, noise=state.noise)


def run_specs(
    policy_name: str,
    specs: list[EpisodeSpec],
    workers: int = 1,
    env_kwargs: dict | None = None,
    *,
    ordered: bool = False,
    noise: ActionNoise | None = None,
) -> Iterator[dict]:
    """Yield the records of ``policy_name``'s episodes ``specs`` as they finish (any order
    with several workers unless ``ordered``), each worker with one env
    (``make_env(**env_kwargs)``) and the policy, with ``noise`` on its actions (None: none); the
    policy name is checked first, in this process."""
    check_policy(policy_name)
    if not specs:
        return
    setup_args = (policy_name, env_kwargs or {}, noise)
    with WorkerPool(PolicyEnv.build, setup_args, workers=max(1, min(workers, len(specs)))) as pool:
        yield from pool.imap(_episode_task, specs, ordered=ordered)
