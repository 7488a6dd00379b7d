"""Pile libraries: many generated piles in one ``.npz`` file, and ``craneassist piles``.

A library is generated deterministically from one seed: pile ``k`` is drawn from its own
derived seed ``pile_seed(seed, k)`` with ``n_logs = min + k % (max - min + 1)`` logs
(sizes cycle, so every size is equally represented), so one pile can be regenerated
alone with :func:`craneassist.sim.piles.generate_pile`.

File format (``numpy.savez_compressed``, read with ``allow_pickle=False``): the arrays
``format`` (the tag ``craneassist-pile-library``), ``version`` (``FORMAT_VERSION``),
``header`` (JSON: seed, split, sizes, config), and per pile: ``seeds``, ``n_logs``,
``terrain_heights`` (N, g, g) and ``terrain_size``, the logs of all piles concatenated
(``log_poses`` (sum n, 7), ``greys``), ``targets`` (N, 4), ``target_index``,
``settle_time``, ``discards``; the reconstructions as ``recon_height_mm`` (int16 mm) and
``recon_grey`` (uint8), ``recon_extent``, ``recon_ground``. Poses and terrain are stored
exactly (float64); the reconstructions are quantised to 1 mm and 1/255 grey.

Shipped libraries (``craneassist/sim/data/``): ``train`` (40 piles, seed 1) and ``eval``
(40 piles, seed 2; disjoint pile seeds), 2-5 logs, written by::

    craneassist piles generate --n 40 --seed 1 --split train --out craneassist/sim/data/piles_train.npz
    craneassist piles generate --n 40 --seed 2 --split eval --out craneassist/sim/data/piles_eval.npz

CLI::

    craneassist piles generate --n N --seed S --out FILE [--min-logs 2 --max-logs 5 --split NAME]
    craneassist piles info FILE|train|eval
    craneassist piles render FILE|train|eval [--index K] --out PNG
"""

from __future__ import annotations

import json
import time
import zipfile
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from craneassist.errors import InvalidInput
from craneassist.sim.config import SimConfig
from craneassist.sim.piles import Pile, generate_pile
from craneassist.sim.terrain import Terrain
from craneassist.vcam.reconstruction import Reconstruction

FORMAT_TAG = "craneassist-pile-library"
FORMAT_VERSION = 1
SHIPPED = {"train": "piles_train.npz", "eval": "piles_eval.npz"}
SHIPPED_SEEDS = {"train": 1, "eval": 2}
_REQUIRED = (
    "format",
    "version",
    "header",
    "seeds",
    "n_logs",
    "terrain_heights",
    "terrain_size",
    "log_poses",
    "greys",
    "targets",
    "target_index",
    "settle_time",
    "discards",
)


def pile_seed(seed: int, index: int) -> int:
    """The seed of pile ``index`` of a library generated from ``seed`` (a 32-bit integer)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


@dataclass(frozen=True)
class PileLibrary:
    """An ordered collection of piles (indexable, iterable) with its provenance.

    Attributes:
        piles: the piles.
        seed: the library seed they were drawn from (None if assembled by hand).
        split: a name: ``train``, ``eval`` or anything else.
        header: free JSON-able metadata (config, generation time, ...).
    """

    piles: tuple[Pile, ...]
    seed: int | None = None
    split: str = "custom"
    header: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "piles", tuple(self.piles))
        if not all(isinstance(p, Pile) for p in self.piles):
            raise InvalidInput("a PileLibrary holds Pile objects only")

    def __len__(self) -> int:
        return len(self.piles)

    def __getitem__(self, index: int) -> Pile:
        return self.piles[index]

    def __iter__(self) -> Iterator[Pile]:
        return iter(self.piles)

    @property
    def discards(self) -> int:
        """Draws discarded (not settled in time) while generating these piles."""
        return int(sum(p.discards for p in self.piles))

    @property
    def discard_rate(self) -> float:
        """Discarded draws / all draws (0 for an empty library)."""
        total = len(self) + self.discards
        return self.discards / total if total else 0.0

    def summary(self) -> dict:
        """Count, logs-per-pile histogram, seeds, split, discard rate, settle times."""
        n_logs = [p.n_logs for p in self.piles]
        settle = np.array([p.settle_time for p in self.piles], dtype=float)
        relief = np.array([p.terrain.relief for p in self.piles], dtype=float)
        return {
            "count": len(self),
            "split": self.split,
            "seed": self.seed,
            "logs_per_pile": {int(k): n_logs.count(k) for k in sorted(set(n_logs))},
            "pile_seeds": [p.seed for p in self.piles],
            "discards": self.discards,
            "discard_rate": self.discard_rate,
            "settle_time_median": float(np.nanmedian(settle)) if len(settle) else float("nan"),
            "settle_time_max": float(np.nanmax(settle)) if len(settle) else float("nan"),
            "relief_mean": float(relief.mean()) if len(relief) else float("nan"),
            "relief_range": (float(relief.min()), float(relief.max())) if len(relief) else None,
            "reconstruction": self.piles[0].reconstruction.shape
            if len(self) and self.piles[0].reconstruction is not None
            else None,
        }

    # -- persistence --------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the library to ``path`` (a single compressed ``.npz``); returns the path."""
        path = Path(path)
        if path.suffix != ".npz":
            raise InvalidInput(f"a pile library file must end in .npz, got {str(path)!r}")
        piles = self.piles
        recon = [p.reconstruction for p in piles]
        has_recon = bool(piles) and all(r is not None for r in recon)
        header = {
            "seed": self.seed,
            "split": self.split,
            "count": len(piles),
            "has_reconstruction": has_recon,
            **{k: v for k, v in self.header.items() if k not in ("seed", "split", "count")},
        }
        grid = piles[0].terrain.grid if piles else 0
        if any(p.terrain.grid != grid for p in piles):
            raise InvalidInput("every pile of a library must have the same terrain grid")
        arrays: dict[str, np.ndarray] = {
            "format": np.array(FORMAT_TAG),
            "version": np.array(FORMAT_VERSION),
            "header": np.array(json.dumps(header)),
            "seeds": np.array([p.seed for p in piles], dtype=np.int64),
            "n_logs": np.array([p.n_logs for p in piles], dtype=np.int64),
            "terrain_heights": np.array(
                [p.terrain.heights for p in piles], dtype=np.float64
            ).reshape(len(piles), grid, grid),
            "terrain_size": np.array([p.terrain.size for p in piles], dtype=np.float64),
            "log_poses": np.concatenate([p.log_poses for p in piles])
            if piles
            else np.zeros((0, 7)),
            "greys": np.concatenate([p.greys for p in piles]) if piles else np.zeros(0),
            "targets": np.array([p.target for p in piles], dtype=np.float64).reshape(len(piles), 4),
            "target_index": np.array([p.target_index for p in piles], dtype=np.int64),
            "settle_time": np.array([p.settle_time for p in piles], dtype=np.float64),
            "discards": np.array([p.discards for p in piles], dtype=np.int64),
        }
        if has_recon:
            shapes = {r.shape for r in recon}  # type: ignore[union-attr]
            if len(shapes) != 1:
                raise InvalidInput(
                    f"reconstructions of one library must share a shape, got {shapes}"
                )
            h = np.array([r.height for r in recon])  # type: ignore[union-attr]
            if np.abs(h).max(initial=0.0) > 32.0:
                raise InvalidInput("reconstruction heights beyond +-32 m cannot be stored")
            arrays["recon_height_mm"] = np.round(h * 1000.0).astype(np.int16)
            g = np.array([r.grey for r in recon])  # type: ignore[union-attr]
            arrays["recon_grey"] = np.round(np.clip(g, 0, 1) * 255).astype(np.uint8)
            arrays["recon_extent"] = np.array([r.extent for r in recon], dtype=np.float64)  # type: ignore[union-attr]
            arrays["recon_ground"] = np.array([r.ground for r in recon], dtype=np.float64)  # type: ignore[union-attr]
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, **arrays)
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> PileLibrary:
        """Read a library written by :meth:`save`.

        Raises:
            InvalidInput: the file is missing, not an ``.npz``, not a pile library, of
                another format version, or inconsistent.
        """
        path = Path(path)
        if not path.is_file():
            raise InvalidInput(f"pile library {str(path)!r}: no such file")
        try:
            with np.load(path, allow_pickle=False) as z:
                missing = [k for k in _REQUIRED if k not in z.files]
                if "format" in missing or (not missing and str(z["format"]) != FORMAT_TAG):
                    raise InvalidInput(
                        f"{str(path)!r} is not a craneassist pile library (no {FORMAT_TAG!r} tag)"
                    )
                version = int(z["version"]) if "version" in z.files else -1
                if version != FORMAT_VERSION:
                    raise InvalidInput(
                        f"{str(path)!r} is pile library format version {version}; this craneassist "
                        f"reads version {FORMAT_VERSION} (regenerate it with 'craneassist piles generate')"
                    )
                if missing:
                    raise InvalidInput(
                        f"{str(path)!r} is a damaged pile library: missing {missing}"
                    )
                data = {k: z[k] for k in z.files}
        except InvalidInput:
            raise
        except (zipfile.BadZipFile, OSError, ValueError, KeyError, EOFError, TypeError) as exc:
            raise InvalidInput(
                f"{str(path)!r} is not a readable pile library ({type(exc).__name__}: {exc})"
            ) from exc
        return cls._from_arrays(data, str(path))

    @classmethod
    def _from_arrays(cls, d: dict[str, np.ndarray], where: str) -> PileLibrary:
        try:
            header = json.loads(str(d["header"]))
            if not isinstance(header, dict):
                raise ValueError("header is not a JSON object")
            n_logs = d["n_logs"].astype(int)
            n = len(n_logs)
            offsets = np.concatenate([[0], np.cumsum(n_logs)])
            for key, shape in (
                ("seeds", (n,)),
                ("terrain_size", (n,)),
                ("targets", (n, 4)),
                ("target_index", (n,)),
                ("settle_time", (n,)),
                ("discards", (n,)),
                ("log_poses", (int(offsets[-1]), 7)),
                ("greys", (int(offsets[-1]),)),
            ):
                if d[key].shape != shape:
                    raise ValueError(f"{key} has shape {d[key].shape}, expected {shape}")
            if d["terrain_heights"].shape[0] != n:
                raise ValueError("terrain_heights does not match the pile count")
            has_recon = "recon_height_mm" in d
            piles = []
            for k in range(n):
                recon = None
                if has_recon:
                    recon = Reconstruction(
                        height=d["recon_height_mm"][k].astype(np.float32) / 1000.0,
                        grey=d["recon_grey"][k].astype(np.float32) / 255.0,
                        extent=tuple(d["recon_extent"][k]),
                        ground=float(d["recon_ground"][k]),
                    )
                a, b = offsets[k], offsets[k + 1]
                piles.append(
                    Pile(
                        seed=int(d["seeds"][k]),
                        n_logs=int(n_logs[k]),
                        terrain=Terrain(d["terrain_heights"][k], float(d["terrain_size"][k])),
                        log_poses=d["log_poses"][a:b],
                        greys=d["greys"][a:b],
                        target=d["targets"][k],
                        target_index=int(d["target_index"][k]),
                        reconstruction=recon,
                        settle_time=float(d["settle_time"][k]),
                        discards=int(d["discards"][k]),
                    )
                )
        except InvalidInput as exc:
            raise InvalidInput(f"{where!r} is a damaged pile library: {exc}") from exc
        except (ValueError, KeyError, IndexError, TypeError) as exc:
            raise InvalidInput(f"{where!r} is a damaged pile library: {exc}") from exc
        seed = header.get("seed")
        return cls(
            tuple(piles),
            None if seed is None else int(seed),
            str(header.get("split", "custom")),
            header,
        )


class _PileMaker:
    """A worker's state for :func:`generate_library`: the simulator config and the capture flag."""

    def __init__(self, sim: SimConfig, capture: bool):
        self.sim, self.capture = sim, capture


def _make_pile(state: _PileMaker, job: tuple[int, int]) -> Pile:
    seed, n_logs = job
    return generate_pile(seed, n_logs, state.sim, capture=state.capture)


def generate_library(
    n: int,
    seed: int,
    n_logs: tuple[int, int] = (2, 5),
    split: str = "custom",
    progress: bool = False,
    cfg: SimConfig | None = None,
    capture: bool = True,
    workers: int = 1,
) -> PileLibrary:
    """Generate ``n`` piles deterministically from ``seed`` (see the module docstring).

    Args:
        n: number of piles (>= 1).
        seed: library seed (non-negative integer).
        n_logs: (min, max) logs per pile, sizes cycling over the range.
        split: name stored in the library.
        progress: show a tqdm progress bar (on stderr).
        cfg: simulator config (terrain, logs, pile rules).
        capture: capture each pile's reconstruction.
        workers: worker processes; each pile comes from its own seed, so the library is the
            same for any number of workers.

    Raises:
        InvalidInput: a non-positive ``n``, a negative seed or an empty ``n_logs`` range.
    """
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise InvalidInput(f"the number of piles must be a positive integer, got {n!r}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidInput(f"the library seed must be a non-negative integer, got {seed!r}")
    lo, hi = (int(v) for v in n_logs)
    if not 1 <= lo <= hi:
        raise InvalidInput(
            f"n_logs must be a range (min, max) with 1 <= min <= max, got {n_logs!r}"
        )
    from craneassist.rollout.pool import WorkerPool

    sim = cfg or SimConfig()
    sizes = hi - lo + 1
    jobs = [(pile_seed(seed, k), lo + k % sizes) for k in range(n)]
    t0 = time.perf_counter()
    with WorkerPool(_PileMaker, (sim, capture), workers=workers) as pool:
        made: Iterable[Pile] = pool.imap(_make_pile, jobs)
        if progress:
            from tqdm import tqdm

            made = tqdm(made, total=n, desc="piles", unit="pile")
        piles = list(made)
    elapsed = time.perf_counter() - t0
    header = {
        "n_logs_range": [lo, hi],
        "generation_s": elapsed,
        "config": {
            "terrain": asdict(sim.terrain),
            "log": asdict(sim.log),
            "pile": asdict(sim.pile),
            "physics_hz": sim.machine.physics_hz,
            "solver_iterations": sim.machine.solver_iterations,
        },
    }
    return PileLibrary(tuple(piles), int(seed), str(split), header)


def load_library(name_or_path: str | Path) -> PileLibrary:
    """Load the shipped ``"train"`` or ``"eval"`` library, or a library file by path.

    Raises:
        InvalidInput: an unknown file or a file that is not a pile library.
    """
    key = str(name_or_path)
    if key in SHIPPED:
        from importlib.resources import files

        res = files("craneassist.sim").joinpath("data", SHIPPED[key])
        return PileLibrary.load(Path(str(res)))
    return PileLibrary.load(Path(key))


# --- CLI ----------------------------------------------------------------------------


def format_summary(lib: PileLibrary, where: str) -> str:
    s = lib.summary()
    seeds = s["pile_seeds"]
    shown = ", ".join(str(v) for v in seeds[:6]) + (", ..." if len(seeds) > 6 else "")
    hist = "  ".join(f"{k} logs: {v}" for k, v in s["logs_per_pile"].items())
    lines = [
        f"library       {where}",
        f"format        {FORMAT_TAG} v{FORMAT_VERSION}",
        f"piles         {s['count']}",
        f"split         {s['split']}",
        f"seed          {s['seed']}",
        f"logs/pile     {hist}",
        f"pile seeds    {shown}",
        f"discards      {s['discards']} ({100 * s['discard_rate']:.1f} % of draws did not settle within the limit or crept when respawned)",
        f"settle time   median {s['settle_time_median']:.2f} s, max {s['settle_time_max']:.2f} s",
    ]
    if s["relief_range"] is not None:
        lo, hi = s["relief_range"]
        lines.append(f"relief        mean {s['relief_mean']:.2f} m, range {lo:.2f}-{hi:.2f} m")
    rec = s["reconstruction"]
    lines.append(f"reconstruction {f'{rec[0]} x {rec[1]}' if rec else 'none'}")
    if "generation_s" in lib.header and s["count"]:
        lines.append(f"generation    {lib.header['generation_s'] / s['count']:.2f} s per pile")
    return "\n".join(lines)
