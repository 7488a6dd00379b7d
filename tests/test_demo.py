"""``craneassist demo``: the table of grasps, the frames of the first pile, bad input."""

from __future__ import annotations

import math
import time

import pytest
from PIL import Image

from craneassist.demo import run_demo


def exit_code(argv: list[str]) -> int:
    """``craneassist.cli.main(argv)``'s exit code (argparse's refusals exit by SystemExit)."""
    from craneassist.cli import main as cli

    try:
        return cli(argv)
    except SystemExit as exc:
        return int(exc.code)


def test_demo_runs_library_piles_and_writes_a_frame_every_4_ticks(tmp_path):
    from craneassist.sim.library import load_library

    rows = run_demo("scripted", 1, tmp_path, difficulty=0.0)
    (row,) = rows
    assert row["pile"] == 0 and row["logs"] == load_library("eval")[0].n_logs
    assert row["success"] and 1 <= row["grasped"] <= row["logs"] and row["wall_s"] > 0
    with Image.open(tmp_path / "grasp.gif") as gif:
        # ticks 0, 4, 8, ... before each step, then the final state
        assert gif.n_frames == math.ceil(row["steps"] / 4) + 1
        assert gif.size[0] > gif.size[1]  # the side view beside the camera panel
    assert len(list(tmp_path.glob("grasp_*.png"))) == 4


def test_demo_cli_prints_the_table(tmp_path, capsys):
    out = tmp_path / "d"
    assert (
        exit_code(
            ["demo", "--policy", "scripted", "--piles", "1", "--difficulty", "0", "--out", str(out)]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "pile | logs | result" in text and "1/1 successful" in text
    assert (out / "grasp.gif").is_file()


@pytest.mark.parametrize(
    ("option", "value"), [("--piles", "0"), ("--difficulty", "2"), ("--duration", "-1")]
)
def test_bad_options_exit_2_naming_the_option(tmp_path, capsys, option, value):
    assert exit_code(["demo", option, value, "--out", str(tmp_path / "d")]) == 2
    assert option in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_an_unknown_policy_exits_2_at_once(tmp_path, capsys):
    t0 = time.monotonic()
    assert exit_code(["demo", "--policy", "nosuch", "--out", str(tmp_path / "d")]) == 2
    assert time.monotonic() - t0 < 5.0
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("craneassist demo: error: unknown policy 'nosuch'")
    assert not (tmp_path / "d").exists()


def test_demo_view_writes_a_recording_of_every_tick(tmp_path, capsys):
    pytest.importorskip("rerun")
    from craneassist.view.readback import read_recording

    rrd = tmp_path / "demo.rrd"
    argv = ["demo", "--policy", "scripted", "--piles", "1", "--difficulty", "0"]
    assert exit_code([*argv, "--out", str(tmp_path / "d"), "--view", str(rrd)]) == 0
    text = capsys.readouterr().out
    steps = int(text.split("|")[-2])  # the table's last row: ... | steps | return
    rec = read_recording(rrd)
    assert rec.ticks["/scene/crane/grapple_head"] == list(range(steps + 1))
    assert any(e.startswith("/camera") for e in rec.entities)


def test_in_process_options_are_refused_with_bridge(tmp_path, capsys):
    assert exit_code(["demo", "--bridge", "--piles", "3", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert "--piles" in err and "--out" in err and "--bridge" in err
