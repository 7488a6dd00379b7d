"""``craneassist eval``: records, summary, figures, resume, workers; bad input exits 2 fast."""

from __future__ import annotations

import json
import subprocess
import sys
import time
import zipfile

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from craneassist.rollout import (
    EPISODE_KEYS,
    ActionNoise,
    episode_specs,
    format_summary,
    parse_logs,
    read_records,
    summarize,
    wilson_interval,
)
from craneassist.rollout.evaluate import evaluate, main
from craneassist.sim.config import EnvConfig

FAST = {"config": EnvConfig(pile_library="eval")}


def test_episode_specs_depend_on_seed_and_index_only():
    a = episode_specs(10, 3, (2, 5), 1.0)
    b = episode_specs(4, 3, (2, 5), 1.0)
    assert a[:4] == b
    assert {s.n_logs for s in a} <= {2, 3, 4, 5}
    assert episode_specs(4, 4, (2, 5), 1.0) != b


@pytest.mark.parametrize("bad", ["1-3", "2-6", "5-2", "x", "2-3-4"])
def test_bad_logs_ranges_are_refused(bad):
    with pytest.raises(ValueError):
        parse_logs(bad)


def test_wilson_interval_brackets_the_rate():
    lo, hi = wilson_interval(95, 100)
    assert lo < 0.95 < hi and 0.88 < lo and hi < 0.98


@given(st.integers(1, 5000), st.data())
@settings(max_examples=300, deadline=None)
def test_wilson_interval_holds_the_rate_within_0_and_1(n, data):
    k = data.draw(st.integers(0, n))
    lo, hi = wilson_interval(k, n)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_eval_writes_records_summary_figures_and_resumes(tmp_path):
    out = tmp_path / "ev"
    s = evaluate("scripted", 3, 5, out, difficulty=0.0, progress=False, env_kwargs=FAST)
    recs = read_records(out / "episodes.jsonl")
    assert [r["episode"] for r in recs] == [0, 1, 2]
    assert all(set(EPISODE_KEYS) <= set(r) for r in recs)
    assert s["episodes"] == 3 and s == {
        **summarize(recs),
        **{k: s[k] for k in ("policy", "seed", "difficulty")},
    }
    for f in ("summary.json", "success.png", "targets.png"):
        assert (out / f).stat().st_size > 0
    # an interrupted run: two finished episodes and a torn line; resume finishes it identically
    out2 = tmp_path / "ev2"
    out2.mkdir()
    lines = (out / "episodes.jsonl").read_text().splitlines()
    (out2 / "episodes.jsonl").write_text(lines[0] + "\n" + lines[2] + "\n" + lines[1][:20])
    (out2 / "run.json").write_text((out / "run.json").read_text())
    with pytest.raises(ValueError, match="--resume"):
        evaluate("scripted", 3, 5, out2, difficulty=0.0, progress=False, env_kwargs=FAST)
    evaluate("scripted", 3, 5, out2, difficulty=0.0, resume=True, progress=False, env_kwargs=FAST)
    assert (
        read_records(out2 / "episodes.jsonl") == recs
        or sorted(read_records(out2 / "episodes.jsonl"), key=lambda r: r["episode"]) == recs
    )
    with pytest.raises(ValueError, match="other settings"):
        evaluate(
            "scripted", 3, 6, out2, difficulty=0.0, resume=True, progress=False, env_kwargs=FAST
        )


def test_two_workers_give_the_same_records_as_one(tmp_path):
    one = evaluate(
        "scripted", 2, 9, tmp_path / "a", difficulty=0.0, workers=1, progress=False, env_kwargs=FAST
    )
    two = evaluate(
        "scripted", 2, 9, tmp_path / "b", difficulty=0.0, workers=2, progress=False, env_kwargs=FAST
    )
    ra = read_records(tmp_path / "a" / "episodes.jsonl")
    rb = sorted(read_records(tmp_path / "b" / "episodes.jsonl"), key=lambda r: r["episode"])
    assert ra == rb and one["success_rate"] == two["success_rate"]


def exit_code(argv: list[str]) -> int:
    """``craneassist.cli.main(argv)``'s exit code (argparse's refusals exit by SystemExit)."""
    from craneassist.cli import main as cli

    try:
        return cli(argv)
    except SystemExit as exc:
        return int(exc.code)


def test_cli_reports_bad_input_without_a_traceback(tmp_path, capsys):
    assert exit_code(["eval", "--logs", "1-9", "--out", str(tmp_path)]) == 2
    assert "--logs" in capsys.readouterr().err
    bad = tmp_path / "x"
    bad.mkdir()
    (bad / "episodes.jsonl").write_text(json.dumps({"foo": 1}) + "\n")
    with pytest.raises(ValueError, match="not a craneassist episode"):
        main(["--out", str(bad), "--resume", "--episodes", "1", "--no-progress"])


def test_library_episodes_run_pile_i_and_match_across_policies(tmp_path):
    from craneassist.sim.library import load_library

    lib = load_library("eval")
    a = evaluate("scripted", 3, 0, tmp_path / "a", difficulty=0.0, progress=False, library="eval")
    recs = read_records(tmp_path / "a" / "episodes.jsonl")
    assert [r["pile_seed"] for r in recs] == [lib[i].seed for i in range(3)]
    assert [r["n_logs"] for r in recs] == [lib[i].n_logs for i in range(3)]
    z = evaluate("zero", 3, 0, tmp_path / "z", difficulty=0.0, progress=False, library="eval")
    rz = read_records(tmp_path / "z" / "episodes.jsonl")
    assert [r["target_xy"] for r in rz] == [r["target_xy"] for r in recs]  # same piles, same places
    assert z["success_rate"] == 0.0 and a["success_rate"] > 0.0
    with pytest.raises(ValueError, match="exceeds"):
        evaluate("zero", len(lib) + 1, 0, tmp_path / "big", progress=False, library="eval")


def test_library_placements_come_from_the_seed_and_the_library(tmp_path):
    from craneassist.sim.library import load_library

    lib = load_library("eval")
    kw = {"difficulty": 1.0, "progress": False, "library": "eval"}  # d = 1: placements vary
    evaluate("zero", 2, 0, tmp_path / "seed", **kw)
    evaluate("zero", 2, 0, tmp_path / "lib", library_placements=True, **kw)
    plain = read_records(tmp_path / "seed" / "episodes.jsonl")
    mixed = read_records(tmp_path / "lib" / "episodes.jsonl")
    assert [r["pile_seed"] for r in mixed] == [lib[i].seed for i in range(2)]  # the same piles
    assert all(a["target_xy"] != b["target_xy"] for a, b in zip(plain, mixed))  # placed anew
    run = json.loads((tmp_path / "lib" / "run.json").read_text())
    assert run["library_placements"] is True
    with pytest.raises(ValueError, match="needs --library"):
        evaluate("zero", 1, 0, tmp_path / "x", progress=False, library_placements=True)


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("--episodes", "0"),
        ("--workers", "-1"),
        ("--workers", "0"),
        ("--difficulty", "1.5"),
        ("--seed", "-3"),
        ("--logs", "x"),
    ],
)
def test_bad_counts_exit_2_naming_the_option(tmp_path, capsys, option, value):
    assert exit_code(["eval", option, value, "--out", str(tmp_path / "o")]) == 2
    assert option in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def garbage(path):
    path.write_bytes(b"\x00\x13 not a zip at all \xff" * 50)
    return path


def without_layout(path):
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("hello.txt", "a zip, but not a checkpoint")
    return path


def without_model(path):
    """A zip that passes the quick check (a layout record) but holds no model: it fails in
    the worker processes, which must end the run just as fast."""
    with zipfile.ZipFile(path, "w") as z:
        z.writestr(
            "craneassist_layout.json", json.dumps({"channels": ["depth", "grey"], "state": 16})
        )
    return path


@pytest.mark.parametrize(
    ("make_policy", "message"),
    [
        (lambda tmp: "nosuch", "unknown policy 'nosuch'"),
        (lambda tmp: str(tmp / "missing.zip"), "checkpoint not found"),
        (lambda tmp: str(garbage(tmp / "x.zip")), "is not a craneassist/SB3 checkpoint"),
        (lambda tmp: str(without_layout(tmp / "y.zip")), "not written by craneassist train"),
        (lambda tmp: str(without_model(tmp / "z.zip")), "cannot load checkpoint"),
    ],
    ids=["unknown-name", "missing-checkpoint", "corrupt", "zip-without-layout", "worker-fails"],
)
def test_a_bad_policy_exits_2_at_once_with_one_line(tmp_path, make_policy, message):
    policy = make_policy(tmp_path)
    cmd = [
        sys.executable,
        "-m",
        "craneassist.cli",
        "eval",
        "--policy",
        policy,
        "--episodes",
        "2",
        "--workers",
        "2",
        "--no-progress",
        "--out",
        str(tmp_path / "o"),
    ]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert time.monotonic() - t0 < 20.0
    assert proc.returncode == 2, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("craneassist eval: error: ") and message in last, proc.stderr
    assert "Traceback" not in proc.stderr


# -- action noise ---------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-1.0, 1.0, width=32), min_size=5, max_size=5),
    st.floats(0.0, 5.0),
    st.sets(st.sampled_from("xyzrg"), min_size=1).map(lambda p: "".join(sorted(p))),
    st.integers(0, 2**31 - 1),
)
def test_action_noise_stays_in_bounds_and_leaves_other_parts_exact(action, sigma, parts, seed):
    noise = ActionNoise(sigma, parts)
    a = np.array(action, dtype=np.float32)
    out = noise.apply(a, np.random.default_rng(seed), noise.mask())
    assert out.shape == (5,) and out.dtype == np.float32
    assert np.all(np.abs(out) <= 1.0)
    for k, c in enumerate("xyzrg"):
        if c not in parts or sigma == 0.0:
            assert out[k] == a[k]


@pytest.mark.parametrize(
    ("sigma", "parts"), [(-0.1, "z"), (float("nan"), "z"), (0.1, ""), (0.1, "zq")]
)
def test_bad_action_noise_is_refused(sigma, parts):
    with pytest.raises(ValueError, match="action noise"):
        ActionNoise(sigma, parts)


def test_action_noise_perturbs_the_episodes_the_same_way_on_any_workers(tmp_path):
    def run(name, noise, workers=1, **kw):
        evaluate(
            "servo",
            2,
            4,
            tmp_path / name,
            difficulty=1.0,
            workers=workers,
            progress=False,
            env_kwargs=FAST,
            action_noise=noise,
            **kw,
        )
        recs = read_records(tmp_path / name / "episodes.jsonl")
        return sorted(recs, key=lambda r: r["episode"])

    clean = run("clean", None)
    assert run("zero", ActionNoise(0.0)) == clean  # no noise: the very same episodes
    z = ActionNoise(0.3, "z")
    noisy = run("z1", z)
    assert noisy != clean  # the vertical command was perturbed: another trajectory
    assert [r["pile_seed"] for r in noisy] == [r["pile_seed"] for r in clean]  # same piles
    assert run("z2", z, workers=2) == noisy  # drawn from each episode's seed, not the worker's
    summary = json.loads((tmp_path / "z1" / "summary.json").read_text())
    assert summary["action_noise"] == {"sigma": 0.3, "parts": "z"}
    assert format_summary(summary).endswith("with action noise: std 0.3 of full scale on z")
    assert "noise" not in format_summary(
        json.loads((tmp_path / "clean" / "summary.json").read_text())
    )
    with pytest.raises(ValueError, match="other settings"):  # resume with other noise
        run("z1", ActionNoise(0.1, "z"), resume=True)


@pytest.mark.parametrize(
    ("option", "value"),
    [("--action-noise", "-0.1"), ("--action-noise", "x"), ("--action-noise-parts", "zq")],
)
def test_bad_action_noise_options_exit_2_naming_the_option(tmp_path, capsys, option, value):
    assert exit_code(["eval", option, value, "--out", str(tmp_path / "o")]) == 2
    assert option in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
