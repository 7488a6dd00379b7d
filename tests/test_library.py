"""Pile libraries: round trip, determinism, derived seeds, bad files, CLI, shipped data."""

from __future__ import annotations

import subprocess
import sys
import zipfile

import numpy as np
import pytest

from craneassist.cli import main as cli_main
from craneassist.errors import InvalidInput
from craneassist.sim.library import (
    FORMAT_VERSION,
    PileLibrary,
    generate_library,
    load_library,
    pile_seed,
)
from craneassist.sim.piles import generate_pile


@pytest.fixture(scope="module")
def small():
    return generate_library(2, 123, (2, 3))


def test_round_trip_keeps_everything(small, tmp_path):
    path = small.save(tmp_path / "lib.npz")
    back = PileLibrary.load(path)
    assert len(back) == 2 and back.seed == 123 and back.split == "custom"
    for a, b in zip(small, back, strict=False):
        assert a.seed == b.seed and a.n_logs == b.n_logs and a.target_index == b.target_index
        assert np.array_equal(a.log_poses, b.log_poses)  # exact, float64
        assert np.array_equal(a.terrain.heights, b.terrain.heights)
        assert np.array_equal(a.target, b.target) and np.array_equal(a.greys, b.greys)
        ra, rb = a.reconstruction, b.reconstruction
        assert ra is not None and rb is not None and ra.shape == rb.shape == (128, 128)
        assert np.abs(ra.height - rb.height).max() <= 5e-4 + 1e-6  # 1 mm quantisation
        assert np.abs(ra.grey - rb.grey).max() <= 0.5 / 255 + 1e-6
        assert ra.extent == rb.extent
    # the reconstruction sees the logs: the target's centre is above the ground there
    pl = back[0]
    rec = pl.reconstruction
    x0, x1, y0, y1 = rec.extent
    j = int((pl.target[0] - x0) / (x1 - x0) * rec.shape[1])
    i = int((y1 - pl.target[1]) / (y1 - y0) * rec.shape[0])
    ground = pl.terrain.height_at(pl.target[0], pl.target[1])
    assert rec.height[i, j] > ground + 0.05


def test_sizes_cycle_and_each_pile_regenerates_alone(small):
    assert [pl.n_logs for pl in small] == [2, 3]
    assert [pl.seed for pl in small] == [pile_seed(123, 0), pile_seed(123, 1)]
    alone = generate_pile(pile_seed(123, 1), 3, capture=False)
    assert np.array_equal(alone.log_poses, small[1].log_poses)


def test_same_seed_same_library_other_seed_other_piles():
    a = generate_library(1, 9, (2, 2), capture=False)
    b = generate_library(1, 9, (2, 2), capture=False)
    assert np.array_equal(a[0].log_poses, b[0].log_poses)
    assert pile_seed(9, 0) != pile_seed(10, 0)


def test_worker_processes_give_the_same_library(small):
    two = generate_library(2, 123, (2, 3), workers=2)
    for a, b in zip(small, two, strict=True):
        assert a.seed == b.seed and a.n_logs == b.n_logs and a.target_index == b.target_index
        assert np.array_equal(a.log_poses, b.log_poses)
        assert np.array_equal(a.terrain.heights, b.terrain.heights)
        assert np.array_equal(a.reconstruction.height, b.reconstruction.height)
        assert a.settle_time == b.settle_time and a.discards == b.discards


def test_cli_generate_rejects_zero_workers(tmp_path, capsys):
    out = tmp_path / "no.npz"
    args = ["piles", "generate", "--n", "2", "--seed", "5", "--out", str(out), "--workers", "0"]
    with pytest.raises(SystemExit) as exc:
        cli_main(args)
    assert exc.value.code == 2 and "--workers" in capsys.readouterr().err
    assert not out.exists()


def _expect_invalid(path, match):
    with pytest.raises(InvalidInput, match=match):
        PileLibrary.load(path)


def test_corrupt_or_foreign_files_give_clear_errors(small, tmp_path):
    _expect_invalid(tmp_path / "missing.npz", "no such file")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"this is not a zip archive at all" * 10)
    _expect_invalid(junk, "not a readable pile library")
    good = small.save(tmp_path / "good.npz")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    _expect_invalid(truncated, "pile library")
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, weights=np.zeros(3))
    _expect_invalid(foreign, "not a craneassist pile library")
    # right tag, another version
    with np.load(good) as z:
        data = {k: z[k] for k in z.files}
    np.savez(tmp_path / "v99.npz", **{**data, "version": np.array(99)})
    _expect_invalid(tmp_path / "v99.npz", "version 99")
    # right tag and version, inconsistent content
    np.savez(tmp_path / "bad.npz", **{**data, "targets": np.zeros((5, 4))})
    _expect_invalid(tmp_path / "bad.npz", "damaged")
    np.savez(tmp_path / "nohdr.npz", **{k: v for k, v in data.items() if k != "greys"})
    _expect_invalid(tmp_path / "nohdr.npz", "missing")
    with zipfile.ZipFile(tmp_path / "pickled.npz", "w") as zf:
        zf.writestr("format.npy", b"\x93NUMPY garbage")
    _expect_invalid(tmp_path / "pickled.npz", "pile library")
    assert FORMAT_VERSION == 1


def test_bad_arguments():
    with pytest.raises(InvalidInput, match="number of piles"):
        generate_library(0, 1)
    with pytest.raises(InvalidInput, match="seed"):
        generate_library(1, -3)
    with pytest.raises(InvalidInput, match="n_logs"):
        generate_library(1, 1, (4, 2))


def test_cli_generate_and_info(tmp_path, capsys):
    out = tmp_path / "cli.npz"
    assert (
        cli_main(
            ["piles", "generate", "--n", "2", "--seed", "5", "--out", str(out), "--no-progress"]
        )
        == 0
    )
    assert out.is_file()
    capsys.readouterr()
    assert cli_main(["piles", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "piles         2" in text and "seed          5" in text
    assert "2 logs: 1  3 logs: 1" in text and str(pile_seed(5, 0)) in text
    assert "discards" in text


def test_cli_bad_file_is_a_message_not_a_traceback(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"garbage")
    r = subprocess.run(
        [sys.executable, "-m", "craneassist.cli", "piles", "info", str(junk)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "not a readable pile library" in r.stderr
    assert "Traceback" not in r.stderr


def test_shipped_libraries():
    train, evaluation = load_library("train"), load_library("eval")
    assert (len(train), len(evaluation)) == (40, 40)
    assert (train.split, evaluation.split) == ("train", "eval")
    assert not {p.seed for p in train} & {p.seed for p in evaluation}
    for lib in (train, evaluation):
        assert sorted({p.n_logs for p in lib}) == [2, 3, 4, 5]
        assert all(p.reconstruction is not None for p in lib)
        reliefs = [p.terrain.relief for p in lib]
        assert 0.2 <= min(reliefs) and max(reliefs) <= 0.8
    with pytest.raises(InvalidInput, match="no such file"):
        load_library("trian")
