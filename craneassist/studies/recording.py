"""The one recording format of the studies: episodes with observations, actions and infos.

A recording is a folder::

    DIR/index.jsonl           one JSON line per finished episode (flushed as it finishes)
    DIR/episodes/KEY.npz      that episode's arrays (written before its index line)

An episode counts as recorded once its index line exists, so an interrupted recording keeps
every finished episode and a resumed one records only the rest (a torn last line or an
``.npz`` without its line is simply recorded again). Each index line is the episode's
evaluation record (``craneassist eval``'s keys: ``episode``, ``pile_seed``, ``n_logs``,
``success``, ``return``, ...) plus ``key`` (the file name), ``T`` (steps) and the per-episode
``state_min``/``state_max``/``camera_min``/``camera_max`` (so ranges need no second pass).

Arrays in ``KEY.npz`` (T = steps; row t is what the policy saw at tick t and what it did):

=================  ==================  =========================================================
name               shape, dtype        meaning
=================  ==================  =========================================================
``state``          (T, S) float32      the observation's scalars (S = 16 for the paper's layout,
                                       names in :data:`STATE_NAMES`, :func:`state_names`)
``camera``         (T, C, 64, 64) f16  the virtual camera channels (``channels`` says which);
                                       absent for a camera-less variant
``action``         (T, 5) float32      normalised action: tip velocity x, y, z, rotate, grip
``info_<name>``    (T, ...) float64    the env's info fields of :data:`INFO_FIELDS` at tick t
                                       (``info_stage``: grasp-cycle stage 1-3)
``channels``       (C,) str            camera channel names, e.g. ``["depth", "grey"]``
=================  ==================  =========================================================

Load one with numpy alone::

    import json, numpy as np
    index = [json.loads(l) for l in open("DIR/index.jsonl")]
    ep = np.load(f"DIR/episodes/{index[0]['key']}.npz")
    ep["state"].shape, ep["action"].shape, ep["info_stage"]

or with :func:`read_index`, :func:`load_episode` and :func:`iter_episodes` here.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.sim.observation import PAPER_LAYOUT, RECORDED_INFO, ObservationLayout

#: names of the paper's 16 observation scalars, in the env's order
STATE_NAMES: tuple[str, ...] = PAPER_LAYOUT.scalars
#: info fields stored per step (the numeric ones of the env's info)
INFO_FIELDS: tuple[str, ...] = RECORDED_INFO
CAMERA_DTYPE = np.float16  # half precision: 1e-3 relative error on values in [0, 1]


def state_names(n_state: int) -> list[str]:
    """Names of an observation's ``n_state`` scalars: the paper's 16, then a variant's extras
    (:class:`craneassist.sim.observation.ObservationLayout`)."""
    return list(ObservationLayout.from_record({"state": n_state, "channels": []}).scalars)


class EpisodeRecorder:
    """Collects one episode; pass it as ``run_episode(..., recorder=rec)``."""

    def __init__(self, channels: list[str] | tuple[str, ...] = ("depth", "grey")):
        self.channels = list(channels)
        self.state: list[np.ndarray] = []
        self.camera: list[np.ndarray] = []
        self.action: list[np.ndarray] = []
        self.info: dict[str, list] = {k: [] for k in INFO_FIELDS}

    def __call__(self, obs: dict, action: np.ndarray, info: dict) -> None:
        self.state.append(np.asarray(obs["state"], dtype=np.float32))
        if "camera" in obs:
            self.camera.append(np.asarray(obs["camera"], dtype=CAMERA_DTYPE))
        self.action.append(np.asarray(action, dtype=np.float32))
        for k in INFO_FIELDS:
            v = info.get(k)
            self.info[k].append(np.nan if v is None else np.asarray(v, dtype=np.float64))

    def arrays(self) -> dict[str, np.ndarray]:
        """The episode as the arrays of an ``.npz`` (see the module docstring)."""
        if not self.state:
            raise InvalidInput("nothing recorded: the recorder was never called")
        out = {
            "state": np.stack(self.state),
            "action": np.stack(self.action),
            "channels": np.array(self.channels if self.camera else [], dtype=str),
        }
        if self.camera:
            out["camera"] = np.stack(self.camera)
        for k, v in self.info.items():
            out[f"info_{k}"] = np.stack([np.asarray(x, dtype=np.float64) for x in v])
        return out


def ranges(arrays: dict[str, np.ndarray]) -> dict[str, list[float]]:
    """Per-episode minima and maxima of each scalar and each camera channel."""
    out = {
        "state_min": arrays["state"].min(0).tolist(),
        "state_max": arrays["state"].max(0).tolist(),
    }
    if "camera" in arrays:
        cam = arrays["camera"].astype(np.float32)
        out["camera_min"] = cam.min(axis=(0, 2, 3)).tolist()
        out["camera_max"] = cam.max(axis=(0, 2, 3)).tolist()
    return out


def episode_key(episode: int) -> str:
    return f"{int(episode):06d}"


def write_episode(folder: Path, key: str, arrays: dict[str, np.ndarray]) -> Path:
    """``folder/episodes/KEY.npz``, written atomically (a temporary file renamed)."""
    d = Path(folder) / "episodes"
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"{key}.npz"
    tmp = d / f".{key}.{os.getpid()}.tmp.npz"
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)
    return path


def read_index(folder: Path) -> list[dict]:
    """Index lines of a recording, in episode order; a torn last line is skipped."""
    path = Path(folder) / "index.jsonl"
    if not path.exists():
        return []
    recs = {}
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and "key" in rec:
            recs[rec["key"]] = rec
    return [recs[k] for k in sorted(recs)]


def append_index(folder: Path, record: dict) -> None:
    with (Path(folder) / "index.jsonl").open("a") as f:
        f.write(json.dumps(record) + "\n")
        f.flush()


def clean_index(folder: Path) -> list[dict]:
    """Rewrite the index without a torn line (so appends start on a fresh line)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    recs = read_index(folder)
    (folder / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    return recs


def load_episode(folder: Path, key: str | int) -> dict[str, np.ndarray]:
    """The arrays of one recorded episode (``key``: its index key or episode number)."""
    key = episode_key(key) if isinstance(key, (int, np.integer)) else str(key)
    path = Path(folder) / "episodes" / f"{key}.npz"
    if not path.is_file():
        raise InvalidInput(f"no recorded episode {key!r} in {folder}")
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def iter_episodes(folder: Path) -> Iterator[tuple[dict, dict[str, np.ndarray]]]:
    """(index line, arrays) of every recorded episode, in episode order."""
    for rec in read_index(folder):
        yield rec, load_episode(folder, rec["key"])


def record_episode(env: Any, policy: Any, spec: Any, folder: Path) -> dict:
    """Run one episode (:func:`craneassist.rollout.run_episode`), save its arrays and
    return its index line (the caller appends it, so only one process writes the index)."""
    from craneassist.rollout import run_episode

    rec = EpisodeRecorder(env.unwrapped.layout["channels"])
    record = run_episode(env, policy, spec, recorder=rec)
    arrays = rec.arrays()
    key = episode_key(spec.episode)
    write_episode(folder, key, arrays)
    return {**record, "key": key, "T": int(len(arrays["state"])), **ranges(arrays)}


class _Record:
    """Task function (picklable) of :func:`record`: one episode recorded into ``folder``."""

    def __init__(self, folder: str):
        self.folder = folder

    def __call__(self, env: Any, policy: Any, spec: Any) -> dict:
        return record_episode(env, policy, spec, Path(self.folder))


def record(
    policy: str,
    folder: Path,
    specs: list,
    env_kwargs: dict,
    workers: int = 1,
    ray_address: str | None = None,
    resume: bool = False,
    show: bool = True,
    desc: str = "record",
) -> list[dict]:
    """Record the episodes ``specs`` (:class:`craneassist.rollout.EpisodeSpec`) of
    ``policy`` into ``folder`` on ``workers`` processes (or Ray); on ``resume`` only those not
    yet in the index. Returns the index lines in the order of ``specs``."""
    from craneassist.studies.runner import map_tasks, progress

    folder = Path(folder)
    if not resume and read_index(folder):
        raise InvalidInput(
            f"{folder} already holds a recording; pass --resume or pick another --out"
        )
    done = {r["episode"]: r for r in clean_index(folder)}
    todo = [s for s in specs if s.episode not in done]
    bar = progress(len(specs), len(specs) - len(todo), desc, show)
    try:
        for rec in map_tasks(_Record(str(folder)), todo, policy, env_kwargs, workers, ray_address):
            append_index(folder, rec)
            done[rec["episode"]] = rec
            bar.update(1)
    finally:
        bar.close()
    return [done[s.episode] for s in specs]
