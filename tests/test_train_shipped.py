"""tools/train_shipped.py: the one command that makes the shipped agent, checked without running it
(it takes hours): every command parses, every file a step reads is made by an earlier step, and
the chain ends in the network the package ships."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from craneassist.learning.cli import build_parser, config_from_args  # noqa: E402
from craneassist.policies.ppo import read_layout, shipped_checkpoint  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _tool():
    spec = importlib.util.spec_from_file_location(
        "train_shipped", ROOT / "tools" / "train_shipped.py"
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclass looks itself up there
    spec.loader.exec_module(mod)
    return mod


ts = _tool()


def test_every_file_a_step_reads_is_made_by_an_earlier_step():
    made: list[str] = []
    for i, step in enumerate(ts.STEPS):
        for f in sorted(step.reads()):
            assert any(f == m or f.startswith(m + "/") for m in made), (
                f"step {i + 1} reads {f}, made by no step before it"
            )
        # a step's output is under what it makes, and no two steps make the same thing
        assert step.out == step.makes() or step.out.startswith(step.makes() + "/")
        assert step.makes() not in made, step.makes()
        made.append(step.makes())
    assert (
        ts.STEPS[-1].argv[:3] == ("eval", "--policy", ts.RESULT) and "--record" in ts.STEPS[-1].argv
    )


def test_every_training_command_parses_and_the_chain_ends_in_the_shipped_network():
    trains = [s for s in ts.STEPS if s.argv[:1] == ("train",) and "--grip-gain" not in s.argv]
    cfgs = [
        config_from_args(build_parser().parse_args(list(s.argv[1:]))) for s in trains
    ]  # a bad key raises
    shipped = read_layout(shipped_checkpoint())
    last, cfg = trains[-1], cfgs[-1]
    # the shipped checkpoint records what the last run was: its teacher, seed, stage and run folder
    assert shipped["teacher"] == f"ensemble of {len(cfg.teacher_ensemble)}: " + ", ".join(
        Path(p).name for p in cfg.teacher_ensemble
    )
    assert shipped["seed"] == cfg.seed == 6 and cfg.dagger == 6 and cfg.ensemble_drives == 0.25
    assert shipped["stage"] == f"dagger 5 ({last.makes()})"
    assert next(s for s in ts.STEPS if s.out == ts.RESULT).copy == f"{last.makes()}/dagger_5.zip"
    # every distillation run is labelled by the same five members, each made by a step above
    ens = [c.teacher_ensemble for c in cfgs if c.teacher_ensemble]
    assert len(ens) == 3 and all(tuple(e) == ts.MEMBERS for e in ens)
    assert all(any(s.out == m for s in ts.STEPS) for m in ts.MEMBERS)
    assert all(c.bc_saturation for c in cfgs if c.teacher_ensemble)  # the x16 grip kept


@pytest.mark.parametrize("sub", [("eval",), ("piles", "generate")])
def test_the_other_commands_use_flags_their_parsers_have(sub, capsys):
    from craneassist.cli import main as cli_main

    with pytest.raises(SystemExit):
        cli_main([*sub, "--help"])
    flags = set(re.findall(r"--[\w-]+", capsys.readouterr().out))
    steps = [s for s in ts.STEPS if s.argv[: len(sub)] == sub]
    assert steps
    for s in steps:
        assert {a for a in s.argv if a.startswith("--")} <= flags, s.argv


def test_dry_run_runs_nothing_and_a_made_step_is_skipped(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    lines: list[str] = []
    todo = ts.run(ts.STEPS, dry_run=True, install=True, log=lines.append)
    assert todo == list(ts.STEPS) and list(tmp_path.iterdir()) == []
    assert lines[-1] == f"cp {ts.RESULT} {ts.SHIPPED}"
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "piles_train300.npz").write_bytes(b"x")
    lines.clear()
    todo = ts.run(ts.STEPS, dry_run=True, install=False, log=lines.append)
    assert todo == list(ts.STEPS[1:]) and lines[0].endswith("skip (made): runs/piles_train300.npz")


def test_a_copy_from_a_missing_file_stops_the_chain_and_a_cut_short_run_is_kept(
    tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    copy = next(s for s in ts.STEPS if s.copy)
    with pytest.raises(SystemExit, match=f"{copy.copy} is missing"):
        ts.run((copy,), dry_run=False, install=False, log=lambda m: None)
    assert not Path(copy.out).exists()
    # a run folder without the run's output: moved aside whole, twice without a clash
    step = next(s for s in ts.STEPS if s.makes() != s.out and not s.copy)
    for k in (1, 2):
        Path(step.makes()).mkdir(parents=True)
        (Path(step.makes()) / "train.log").write_text(f"cut {k}")
        aside = ts.set_aside(step)
        assert (
            aside == Path(f"{step.makes()}.cut{k}")
            and (aside / "train.log").read_text() == f"cut {k}"
        )
        assert not Path(step.makes()).exists()
    # a finished run is never moved
    Path(step.out).parent.mkdir(parents=True)
    Path(step.out).write_bytes(b"done")
    assert ts.set_aside(step) is None and Path(step.out).read_bytes() == b"done"


def test_plan_runs_what_is_missing_and_needed_as_make_does():
    steps, n = ts.STEPS, len(ts.STEPS)
    assert ts.plan(steps, exists=lambda p: False) == [True] * n  # from nothing: everything
    assert ts.plan(steps, exists=lambda p: True) == [False] * n
    # the last distillation run reads the five members, its start and the aggregate it goes on from
    last = next(s for s in steps if s.makes() == "runs/agent24-more")
    # (the config file's bc_data and pile_library are overridden by --set, so not read)
    assert {
        *ts.MEMBERS,
        "runs/a23-d4.zip",
        "runs/agent23-wide/demonstrations.npz",
        "runs/piles_train1000b.npz",
    } == last.reads()
    # the first run on the demonstrations reads them and the training piles through its config file
    assert next(s for s in steps if s.makes() == "runs/agent13-fast").reads() == {
        "runs/agent-demos/demonstrations.npz",
        "runs/piles_train300.npz",
    }
    # a grip-gain step reads the checkpoint it scales
    assert next(s for s in steps if s.out == "runs/a19-g16.zip").reads() == {
        "runs/agent19-dagger/dagger_4.zip"
    }
    # only the demonstrations missing, the last run to make: the demonstrations are not made again
    need = ts.plan(
        steps,
        exists=lambda p: (
            p not in {"runs/agent-demos/demonstrations.npz", last.out, ts.RESULT, steps[-1].out}
        ),
    )
    assert not need[2] and need[steps.index(last)]
    # everything but that run's own output made: it and what follows it run, nothing before it
    outs = {s.out for s in steps} - {last.out, ts.RESULT, steps[-1].out}
    need = ts.plan(steps, exists=lambda p: p in outs)
    i = steps.index(last)
    assert need == [False] * i + [True] * (n - i)
    # a member missing while the runs that read it are made: not made again
    assert ts.plan(steps, exists=lambda p: p != "runs/a19-g16.zip") == [False] * n
    # ... but needed again as soon as a run that reads it must run
    need = ts.plan(
        steps, exists=lambda p: p not in {"runs/a19-g16.zip", last.out, ts.RESULT, steps[-1].out}
    )
    assert need[next(k for k, s in enumerate(steps) if s.out == "runs/a19-g16.zip")]
    assert not need[
        next(k for k, s in enumerate(steps) if s.out == "runs/agent19-dagger/dagger_4.zip")
    ]
