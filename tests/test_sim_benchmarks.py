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

    assert env.main(["--steps", "30", "--repeats", "1", "--workers", "0"]) in (0, 1)
    out = capsys.readouterr().out
    assert "env steps/s" in out and "physics" in out and "camera" in out
    assert sim.main(["--steps", "5", "--repeats", "1"]) in (0, 1)
    out = capsys.readouterr().out
    assert "pile: library 'eval'" in out and "overhead of the world" in out
    assert vcam.main(["--renders", "10", "--pybullet", "3"]) in (0, 1)
    assert "virtual camera render 64x64" in capsys.readouterr().out
