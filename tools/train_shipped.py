"""Make the shipped agent (``load("ppo")``) from nothing: every command of its lineage, in order.

One command, run from the repository root, with every seed fixed (docs/training.md, "The command"):

    python tools/train_shipped.py              # the whole chain, about 8 h on 2 cores
    python tools/train_shipped.py --dry-run    # print the commands and what each leaves
    python tools/train_shipped.py --install    # ... then copy the result into the package

It is resumable, as make is: a step runs only if its output file is missing and a later step
that must run needs it, so an interrupted chain goes on from the step it was in (a training run
that was cut short starts again, its old folder moved aside to FOLDER.cutK). The
commands are those of record (docs/training.md); the chain of record was run in pieces, not
in one go, and this script has not been run from nothing to its end (it takes hours), so its
weights are not checked to be bit-identical to the shipped file's. (On the machine of record
``runs/agent22-distil`` has no ``dagger_3.zip``: that run was stopped by hand, so the plan would run
it again if a later step had to run.)
"""

from __future__ import annotations

import argparse
import re
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

#: the five learned agents the shipped network is distilled from (their order is the label's)
MEMBERS = (
    "runs/ppo-g16.zip",
    "runs/a18d6-g16.zip",
    "runs/a20-d4.zip",
    "runs/a19-g16.zip",
    "runs/a20-bc.zip",
)
ENSEMBLE = "teacher_ensemble=[" + ", ".join(f'"{m}"' for m in MEMBERS) + "]"
#: the package's copy of the result (``load("ppo")``)
SHIPPED = "craneassist/policies/data/ppo_grasp.zip"
RESULT = "runs/a24-d5.zip"
#: the repository, where a step's --config file is read from
ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Step:
    """One command (``argv`` after ``craneassist``) or one copy (``copy`` = source), and the file
    it leaves (``out``). A training run or an evaluation makes everything under its ``--out``
    folder."""

    out: str
    argv: tuple[str, ...] = ()
    copy: str = ""
    note: str = ""

    def makes(self) -> str:
        """The file or folder this step writes."""
        if (
            self.argv[:1] in (("train",), ("eval",))
            and "--out" in self.argv
            and "--grip-gain" not in self.argv
        ):
            return self.argv[self.argv.index("--out") + 1]
        return self.out

    def reads(self) -> set[str]:
        """Every ``runs/`` file or folder this step reads. For a training run, the paths in its
        settings as ``craneassist train`` builds them (``--config``, then each ``--set``: a
        setting overridden is not read); for any other step, the paths in its arguments and a
        copy's source."""
        if self.copy:
            return {self.copy}
        if self.argv[:1] != ("train",) or "--grip-gain" in self.argv:  # not a training run
            found = set(re.findall(r"runs/[\w./-]+", " ".join(self.argv)))
        else:
            from craneassist.learning.cli import build_parser, config_from_args

            args = list(self.argv[1:])
            if "--config" in args:
                k = args.index("--config") + 1
                args[k] = str(ROOT / args[k])
            cfg = config_from_args(build_parser().parse_args(args))
            found = {
                p
                for p in (cfg.bc_data, cfg.init_from, cfg.pile_library, *cfg.teacher_ensemble)
                if isinstance(p, str) and p.startswith("runs/")
            }
        mine = self.makes()
        return {f for f in found if f != mine and not f.startswith(mine + "/")}


def made_by(path: str, step: Step) -> bool:
    m = step.makes()
    return path == m or path.startswith(m + "/")


def plan(steps: tuple[Step, ...], exists=lambda p: Path(p).exists()) -> list[bool]:
    """Which steps must run, as make decides: the last step if its output is missing, and any
    step whose output is missing while a step that must run reads what it makes. (A run whose
    results the later steps have already used is not made again.)"""
    need = [False] * len(steps)
    wanted: set[str] = set()
    for i in range(len(steps) - 1, -1, -1):
        step = steps[i]
        if not exists(step.out) and (i == len(steps) - 1 or any(made_by(w, step) for w in wanted)):
            need[i] = True
            wanted |= step.reads()
    return need


def _train(*args: str, out: str, leaves: str, note: str = "") -> Step:
    return Step(out=f"{out}/{leaves}", argv=("train", *args, "--out", out), note=note)


def _sets(*pairs: str) -> tuple[str, ...]:
    return tuple(x for p in pairs for x in ("--set", p))


def _piles(n: int, seed: int, split: str, out: str, note: str = "") -> Step:
    return Step(
        out,
        ("piles", "generate", "--n", str(n), "--seed", str(seed), "--split", split, "--out", out),
        note=note,
    )


def _grip16(ckpt: str, out: str) -> Step:
    return Step(out, ("train", "--grip-gain", ckpt, "16", "--out", out))


def _servo_clone(
    config: str, first: str, more: str, out: str, *first_sets: str
) -> tuple[Step, ...]:
    """The chain for one servo teacher: clone and 6 DAgger rounds, 4 more rounds, grip x16."""
    return (
        _train("--config", config, *_sets(*first_sets), out=first, leaves="dagger_6.zip"),
        _train(
            "--config",
            config,
            *_sets(
                f"bc_data={first}/demonstrations.npz",
                f"init_from={first}/dagger_6.zip",
                "bc_epochs=5",
                "dagger=4",
                "dagger_beta=0.05",
                "dagger_episodes=200",
                "seed=1",
            ),
            out=more,
            leaves="dagger_4.zip",
        ),
        _grip16(f"{more}/dagger_4.zip", out),
    )


def _distil(init: str, data: str, *sets: str, out: str, leaves: str, note: str = "") -> Step:
    """A run that distils the five members (their ensemble labels every state) into ``init``."""
    return _train(
        "--config",
        "configs/agent_press.json",
        *_sets(
            f"init_from={init}",
            f"bc_data={data}",
            ENSEMBLE,
            *sets,
            "bc_saturation=true",
            "dagger_epochs=3",
        ),
        out=out,
        leaves=leaves,
        note=note,
    )


NEW_PILES = (
    "ensemble_drives=0.25",
    "pile_library=runs/piles_train1000b.npz",
    "dagger_episodes=300",
)

STEPS: tuple[Step, ...] = (
    _piles(300, 11, "train", "runs/piles_train300.npz"),
    _piles(1000, 1000, "eval", "runs/piles_eval1000.npz", note="the piles of record"),
    _train(
        "--config",
        "configs/agent_demos.json",
        out="runs/agent-demos",
        leaves="demonstrations.npz",
        note="600 servo demonstrations",
    ),
    # member 1: the fast servo teacher's clone (the chain of _servo_clone, grip x16)
    *_servo_clone(
        "configs/agent_fast.json", "runs/agent13-fast", "runs/agent13-dagger", "runs/ppo-g16.zip"
    ),
    # member 2: the same teacher's first run with its DAgger rounds on fresh piles, grip x16
    _train(
        "--config",
        "configs/agent_fast.json",
        *_sets("bc_data=runs/agent-demos/demonstrations.npz", "pile_library=null"),
        out="runs/agent18-fresh",
        leaves="dagger_6.zip",
    ),
    _grip16("runs/agent18-fresh/dagger_6.zip", "runs/a18d6-g16.zip"),
    # member 3: the press servo teacher's clone (the same chain), grip x16
    *_servo_clone(
        "configs/agent_press.json", "runs/agent19-press", "runs/agent19-dagger", "runs/a19-g16.zip"
    ),
    # members 4 and 5: member 1 refitted on the press teacher's labels, its grip kept
    _train(
        "--config",
        "configs/agent_press.json",
        *_sets(
            "init_from=runs/ppo-g16.zip",
            "bc_data=runs/agent19-dagger/demonstrations.npz",
            "bc_saturation=true",
            "bc_epochs=3",
            "dagger=4",
            "dagger_beta=0.05",
            "dagger_episodes=200",
            "dagger_epochs=5",
            "seed=2",
        ),
        out="runs/agent20-sat",
        leaves="dagger_4.zip",
    ),
    Step("runs/a20-bc.zip", copy="runs/agent20-sat/bc.zip"),
    Step("runs/a20-d4.zip", copy="runs/agent20-sat/dagger_4.zip"),
    # the five distilled into one network, in three runs
    _distil(
        "runs/ppo-g16.zip",
        "runs/agent20-sat/demonstrations.npz",
        "bc_epochs=3",
        "dagger=3",
        "dagger_episodes=200",
        "seed=4",
        out="runs/agent22-distil",
        leaves="dagger_3.zip",
        note="the run of record was stopped in its third refit; its dagger_3 is not used",
    ),
    Step("runs/a22-d2.zip", copy="runs/agent22-distil/dagger_2.zip"),
    _piles(1000, 25000, "train", "runs/piles_train1000b.npz"),
    _distil(
        "runs/a22-d2.zip",
        "runs/agent22-distil/demonstrations.npz",
        *NEW_PILES,
        "bc_epochs=1",
        "dagger=4",
        "seed=5",
        out="runs/agent23-wide",
        leaves="dagger_4.zip",
    ),
    Step("runs/a23-d4.zip", copy="runs/agent23-wide/dagger_4.zip"),
    _distil(
        "runs/a23-d4.zip",
        "runs/agent23-wide/demonstrations.npz",
        *NEW_PILES,
        "bc_epochs=0",
        "dagger=6",
        "seed=6",
        out="runs/agent24-more",
        leaves="dagger_6.zip",
        note="its fifth round is the shipped network, named before any score of the run was seen",
    ),
    Step(RESULT, copy="runs/agent24-more/dagger_5.zip"),
    Step(
        "runs/record-a24-d5/summary.json",
        (
            "eval",
            "--policy",
            RESULT,
            "--episodes",
            "1000",
            "--library",
            "runs/piles_eval1000.npz",
            "--seed",
            "1",
            "--out",
            "runs/record-a24-d5",
            "--record",
            "--no-progress",
        ),
        note="the evaluation of record, written into the checkpoint",
    ),
)


def describe(step: Step) -> str:
    what = f"cp {step.copy} {step.out}" if step.copy else shlex.join(("craneassist", *step.argv))
    return what + (f"    # {step.note}" if step.note else "")


def set_aside(step: Step) -> Path | None:
    """A training run's folder left by a run that was cut short (its output missing), moved to
    ``FOLDER.cutK`` so that the new run starts clean and nothing of the old one is lost."""
    d = Path(step.makes())
    if step.copy or d == Path(step.out) or not d.is_dir() or Path(step.out).exists():
        return None
    k = 1
    while (aside := d.with_name(f"{d.name}.cut{k}")).exists():
        k += 1
    d.rename(aside)
    return aside


def run(steps: tuple[Step, ...], dry_run: bool, install: bool, log=print) -> list[Step]:
    """Run the steps whose output is missing, in order; returns the steps run (or, dry, to run)."""
    done = []
    need = plan(steps)
    for i, step in enumerate(steps, 1):
        if not need[i - 1]:
            why = "made" if Path(step.out).exists() else "what it makes is used already"
            log(f"[{i}/{len(steps)}] skip ({why}): {step.out}")
            continue
        log(f"[{i}/{len(steps)}] {describe(step)}")
        done.append(step)
        if dry_run:
            continue
        t0 = time.monotonic()
        if step.copy:
            if not Path(step.copy).is_file():
                raise SystemExit(f"step {i}: {step.copy} is missing (its run did not leave it)")
            tmp = Path(step.out + ".part")
            shutil.copyfile(step.copy, tmp)
            tmp.replace(step.out)
        else:
            aside = set_aside(step)
            if aside:
                log(f"[{i}/{len(steps)}] its cut-short run moved aside to {aside}")
            rc = subprocess.run([sys.executable, "-m", "craneassist.cli", *step.argv]).returncode
            if rc != 0 or not Path(step.out).exists():
                raise SystemExit(
                    f"step {i} failed (exit {rc}; {step.out} not written): {describe(step)}"
                )
        log(f"[{i}/{len(steps)}] done in {(time.monotonic() - t0) / 60:.1f} min: {step.out}")
    if install:
        if dry_run:
            log(f"cp {RESULT} {SHIPPED}")
        else:
            shutil.copyfile(RESULT, SHIPPED)
            log(f'installed {RESULT} as {SHIPPED} (load("ppo"))')
    return done


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    ap.add_argument(
        "--install", action="store_true", help=f"at the end, copy {RESULT} to {SHIPPED}"
    )
    a = ap.parse_args(argv)
    if not Path("configs/agent_press.json").is_file():
        raise SystemExit("run it from the repository root (configs/ is not here)")
    run(STEPS, a.dry_run, a.install)
    return 0


if __name__ == "__main__":
    sys.exit(main())
