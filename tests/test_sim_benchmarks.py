"""``craneassist bench env|sim|vcam``: the CLI convention, and tiny runs that print their figures."""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys

import pytest

pytest.importorskip("pybullet")
pytest.importorskip("gymnasium")

from craneassist.argtypes import HelpFormatter  # noqa: E402

BENCHES = ("env", "sim", "vcam")


def _parser(name: str) -> argparse.ArgumentParser:
    mod = importlib.import_module(f"craneassist.benchmarks.{name}")
    parser = argparse.ArgumentParser(
        prog=f"craneassist bench {name}", formatter_class=HelpFormatter
    )
    mod.configure(parser)
    return parser


@pytest.mark.parametrize("name", BENCHES)
def test_every_option_has_help_and_the_module_is_light(name):
    for action in _parser(name)._actions:
        assert action.help, (name, action.dest)
    mod = importlib.import_module(f"craneassist.benchmarks.{name}")
    first = mod.__doc__.strip().split("\n\n")[0]
    assert first.endswith(".") and first[0].isupper()
    code = (
        f"import sys, craneassist.benchmarks.{name}; "
        "print([m for m in ('pybullet', 'gymnasium', 'torch', 'pinocchio') if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "[]", out.stderr


@pytest.mark.parametrize(
    ("name", "argv"),
    [("env", ["--steps", "0"]), ("sim", ["--repeats", "x"]), ("vcam", ["--size", "-1"])],
)
def test_bad_input_exits_2_naming_the_option(name, argv, capsys):
    mod = importlib.import_module(f"craneassist.benchmarks.{name}")
    with pytest.raises(SystemExit) as exc:
        mod.main(argv)
    assert exc.value.code == 2
    assert argv[0] in capsys.readouterr().err


def test_tiny_runs_print_their_figures(capsys):
    from craneassist.benchmarks import env, sim, vcam

    argv = ["--steps", "30", "--repeats", "1", "--workers", "0", "--blocks", "2"]
    assert env.main([*argv, "--block-steps", "10"]) in (0, 1)
    out = capsys.readouterr().out
    assert "env steps/s" in out and "physics" in out and "camera" in out
    assert "env step / reference workload:" in out
    assert sim.main(["--steps", "5", "--repeats", "1"]) in (0, 1)
    out = capsys.readouterr().out
    assert "pile: library 'eval'" in out and "overhead of the world" in out
    assert vcam.main(["--renders", "10", "--pybullet", "3"]) in (0, 1)
    assert "virtual camera render 64x64" in capsys.readouterr().out


def test_reference_workload_is_the_same_heap_every_time():
    from craneassist.benchmarks.env import reference_workload
    from craneassist.sim.bullet import import_pybullet

    p = import_pybullet()
    client, run = reference_workload(60.0, 50)
    try:
        poses = []
        for _ in range(2):
            run(30)
            poses.append(
                [p.getBasePositionAndOrientation(b, physicsClientId=client)[0] for b in range(1, 6)]
            )
        assert poses[0] == poses[1]  # restored to the same settled heap before each block
        assert len(p.getContactPoints(physicsClientId=client)) >= 5  # resting on each other
    finally:
        p.disconnect(physicsClientId=client)
