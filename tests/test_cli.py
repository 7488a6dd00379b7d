"""The ``craneassist`` command line: one tree, fast help, clear errors, quiet pipes."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import pytest

from craneassist import cli

HEAVY = ("torch", "pybullet", "zenoh", "pinocchio", "stable_baselines3", "matplotlib")
LEAVES = [" ".join(c.words) for c in cli.COMMANDS if cli._usable(c)]


def _run(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "craneassist.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def _leaf_parser(words: list[str]) -> argparse.ArgumentParser:
    root = cli.build_parser(words)
    parser = root
    for word in words:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[word]
    return parser


@pytest.mark.parametrize("leaf", LEAVES)
def test_help_of_every_command_imports_nothing_heavy(leaf):
    code = (
        "import sys\n"
        "from craneassist import cli\n"
        "try:\n"
        f"    cli.main({leaf.split()!r} + ['--help'])\n"
        "except SystemExit as e:\n"
        "    assert e.code == 0, e.code\n"
        f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]", f"{leaf} --help imported heavy packages"


@pytest.mark.parametrize("leaf", LEAVES)
def test_every_option_has_help_and_the_description_is_a_sentence(leaf):
    parser = _leaf_parser(leaf.split())
    assert parser.description and parser.description.rstrip().endswith("."), parser.description
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction) or not action.option_strings:
            continue
        if action.help is argparse.SUPPRESS:  # an internal option, hidden from users
            continue
        assert action.help, (leaf, action.option_strings)


@pytest.mark.parametrize("group", sorted(cli.GROUPS))
def test_a_group_without_its_sub_command_lists_them_and_exits_2(group):
    out = _run(group)
    assert out.returncode == 2
    subs = [c.words[1] for c in cli.COMMANDS if c.words[0] == group and cli._usable(c)]
    assert subs and all(s in out.stderr for s in subs)


def test_the_root_without_a_command_lists_the_commands_and_exits_2():
    out = _run()
    assert out.returncode == 2
    for word in ("demo", "eval", "train", "bridge", "bench"):
        assert word in out.stderr


def test_an_unknown_command_exits_2_and_names_the_choices():
    out = _run("nosuch")
    assert out.returncode == 2
    assert "nosuch" in out.stderr and "demo" in out.stderr


def test_version():
    from craneassist import __version__

    out = _run("--version")
    assert out.returncode == 0 and __version__ in out.stdout


def test_a_closed_pipe_gives_no_traceback():
    proc = subprocess.Popen(
        [sys.executable, "-m", "craneassist.cli", "bench", "resolver", "--help"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.close()  # the reader leaves before the command writes
    _, err = proc.communicate(timeout=60)
    assert b"Traceback" not in err and b"BrokenPipe" not in err, err.decode()


BAD_INPUT = [
    (["demo", "--piles", "0"], "--piles"),
    (["train", "--bc-demos", "-5"], "--bc-demos"),
    (["eval", "--workers", "-1"], "--workers"),
    (["eval", "--episodes", "0"], "--episodes"),
    (["eval", "--difficulty", "1.5"], "--difficulty"),
    (["bridge", "mixer", "--rate", "-20"], "--rate"),
    (["bridge", "sim", "--pile", "99999"], "--pile"),
    (["bridge", "mixer", "--listen", "tcp/not an endpoint"], "--listen"),
    (["piles", "generate", "--n", "0", "--seed", "1", "--out", "x.npz"], "--n"),
]


@pytest.mark.parametrize(("argv", "option"), BAD_INPUT, ids=[" ".join(a) for a, _ in BAD_INPUT])
def test_bad_counts_and_rates_exit_2_naming_the_option(argv, option, tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "craneassist.cli", *argv],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
        check=False,
    )
    assert out.returncode == 2, out.stdout + out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert option in last, last
    assert "Traceback" not in out.stderr
    assert not list(tmp_path.iterdir()), "bad input must fail before any work"


def test_library_errors_are_one_line_with_exit_2(tmp_path):
    out = _run("eval", "--policy", str(tmp_path / "missing.zip"), "--episodes", "1")
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert "missing.zip" in out.stderr.strip().splitlines()[-1]


def test_the_pybullet_banner_is_silenced(tmp_path):
    out = _run(
        "eval", "--policy", "zero", "--episodes", "1", "--workers", "1", "--no-progress",
        "--out", str(tmp_path / "e"), timeout=180,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "pybullet build time" not in out.stdout + out.stderr
    summary = json.loads((tmp_path / "e" / "summary.json").read_text())
    assert summary["episodes"] == 1


def test_verbosity_may_come_before_the_command():
    out = _run("-q", "piles", "info", "eval")
    assert out.returncode == 0, out.stderr
    assert "piles" in out.stdout and "40" in out.stdout


def _episodes(folder, successes, pile_seed=7):
    folder.mkdir()
    lines = [
        json.dumps(
            {
                "episode": i,
                "pile_seed": pile_seed + i,
                "n_logs": 2 + i % 4,
                "success": ok,
                "n_grasped": 2 if ok else 0,
                "return": 1.0,
                "r_target": 1.0,
                "r_guide": 0.0,
                "r_energy": 0.0,
                "target_xy": [1.0, float(i)],
                "grasp_xy": [1.0, float(i)],
                "steps": 50,
            }
        )
        for i, ok in enumerate(successes)
    ]
    (folder / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    return str(folder)


def test_compare_pairs_two_runs_and_refuses_runs_on_other_piles(tmp_path):
    a = _episodes(tmp_path / "first", [True, False, True, False, True, True, True, True])
    b = _episodes(tmp_path / "second", [True, True, True, True, False, True, True, True])
    out = _run("compare", a, b)
    assert out.returncode == 0, out.stderr
    assert "second" in out.stdout and "| 5 | 0 | 2 | 1 |" in out.stdout  # both, neither, won, lost
    other = _episodes(tmp_path / "other", [True] * 8, pile_seed=100)
    bad = _run("compare", a, other)
    assert bad.returncode == 2 and "pile_seed" in bad.stderr
    assert "Traceback" not in bad.stderr
