"""The learning-efficiency table of finished runs."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("stable_baselines3")

from craneassist.learning.cli import main  # noqa: E402
from craneassist.learning.report import chained_evals, first_reaching  # noqa: E402


def test_learning_efficiency_is_the_first_evaluation_at_each_level(tmp_path, capsys):
    evals = [
        {"stage": "bc", "env_steps": 100, "wall_s": 60.0, "success": 0.55},
        {"stage": "dagger 1", "env_steps": 200, "wall_s": 120.0, "success": 0.45},
        {"stage": "dagger 2", "env_steps": 300, "wall_s": 180.0, "success": 0.85},
    ]
    hits = first_reaching(evals)
    assert hits[0.5]["env_steps"] == 100 and hits[0.8]["stage"] == "dagger 2" and hits[0.9] is None

    (tmp_path / "evals.jsonl").write_text("\n".join(json.dumps(e) for e in evals))
    assert main(["--report", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "85.0%" in out and "not reached" in out and "300 steps" in out
    with pytest.raises(ValueError, match="evals.jsonl"):
        main(["--report", str(tmp_path / "nope")])


def test_a_resumed_run_is_reported_counting_on_from_the_run_it_resumed(tmp_path, capsys):

    first, second = tmp_path / "a", tmp_path / "b"
    for d, evals in (
        (
            first,
            [
                {"stage": "ppo 100", "env_steps": 100, "wall_s": 50.0, "success": 0.0},
                {"stage": "final", "env_steps": 120, "wall_s": 60.0, "success": 0.1},
            ],
        ),
        (second, [{"stage": "ppo 200", "env_steps": 80, "wall_s": 40.0, "success": 0.6}]),
    ):
        d.mkdir()
        (d / "evals.jsonl").write_text("\n".join(json.dumps(e) for e in evals))
    chain = chained_evals([first, second])
    assert [e["env_steps"] for e in chain] == [100, 120, 200]
    assert chain[-1]["wall_s"] == 100.0 and chain[-1]["stage"] == "ppo 200"
    assert main(["--report", f"{first}+{second}"]) == 0
    assert "200 steps, 2 min (ppo 200)" in capsys.readouterr().out
