"""``craneassist compare``: paired comparison of evaluation runs on synthetic episode records."""

from __future__ import annotations

import argparse
import json
import math
from fractions import Fraction

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from craneassist.errors import InvalidInput
from craneassist.rollout import compare as cmp


def record(i: int, success: bool, n_grasped: int = 1, n_logs: int | None = None) -> dict:
    """An episode record in the format ``craneassist eval`` writes."""
    n_logs = 2 + i % 4 if n_logs is None else n_logs
    return {
        "episode": i,
        "pile_seed": 3519158112 + 7919 * i,
        "n_logs": n_logs,
        "success": success,
        "n_grasped": n_grasped if success else 0,
        "return": 23.25 if success else -1.5,
        "r_target": 23.5,
        "r_guide": 0.28,
        "r_energy": -0.53,
        "target_xy": [round(1.5 + 0.01 * i, 4), -5.8835],
        "grasp_xy": [1.6424, -5.6516],
        "steps": 98,
    }


def write_run(folder, records, extra_lines=()):
    folder.mkdir(parents=True, exist_ok=True)
    lines = [json.dumps(r) for r in records] + list(extra_lines)
    (folder / "episodes.jsonl").write_text("".join(line + "\n" for line in lines))
    return folder


def exact_two_sided(won: int, lost: int) -> float:
    """The two-sided binomial test at one half by its definition: the probability of every
    outcome no more likely than the one observed, in exact fractions."""
    n = won + lost
    if n == 0:
        return 1.0
    here = math.comb(n, won)
    total = sum(math.comb(n, i) for i in range(n + 1) if math.comb(n, i) <= here)
    return float(Fraction(total, 2**n))


# the hand-made case: 8 episodes, pile sizes 2, 3, 4, 5, 2, 3, 4, 5
BASE = [True, True, False, False, True, False, True, True]
OTHER = [True, False, True, True, True, True, False, True]
# both: 0, 4, 7 -> 3; neither: none; won (other succeeded, base failed): 2, 3, 5 -> 3;
# lost: 1, 6 -> 2


def hand_made(tmp_path):
    a = write_run(
        tmp_path / "base-run", [record(i, s, n_grasped=1 + i % 3) for i, s in enumerate(BASE)]
    )
    b = write_run(tmp_path / "other-run", [record(i, s, n_grasped=2) for i, s in enumerate(OTHER)])
    return a, b


def test_counts_rates_and_shares_on_a_hand_made_case(tmp_path):
    a, b = hand_made(tmp_path)
    runs = cmp.load_runs([a, b / "episodes.jsonl"])
    assert [name for name, _ in runs] == ["base-run", "other-run"]
    result = cmp.compare(runs)
    base, other = result["runs"]
    assert result["pile_sizes"] == [2, 3, 4, 5]
    assert (base["episodes"], base["successes"], base["success_rate"]) == (8, 5, 5 / 8)
    assert (other["successes"], other["success_rate"]) == (6, 6 / 8)
    lo, hi = base["ci95"]
    assert lo < 5 / 8 < hi
    # pile size 2 is episodes 0 and 4; size 3 is 1 and 5
    assert base["by_pile_size"]["2"]["success_rate"] == 1.0
    assert base["by_pile_size"]["3"]["success_rate"] == 0.5
    assert other["by_pile_size"]["4"]["success_rate"] == 0.5
    assert base["by_pile_size"]["5"]["episodes"] == 2
    # base's successes 0, 1, 4, 6, 7 grasp 1, 2, 2, 1, 2 logs
    assert (base["multi_log"], base["multi_log_share"]) == (3, 3 / 5)
    assert other["multi_log_share"] == 1.0
    (pair,) = result["pairs"]
    assert (pair["run"], pair["against"]) == ("other-run", "base-run")
    assert (pair["both"], pair["neither"], pair["won"], pair["lost"]) == (3, 0, 3, 2)
    assert pair["mcnemar_p"] == pytest.approx(1.0)  # 3 against 2 is as likely as it gets

    text = cmp.format_markdown(result)
    assert "| base-run | 8 | 62.5 %" in text
    assert "| other-run | +12.5 pp | 3 | 0 | 3 | 2 | 1.000 |" in text
    assert "2 logs (n=2)" in text and "5 logs (n=2)" in text
    assert "60.0 % (3/5)" in text


@pytest.mark.parametrize(
    ("won", "lost"), [(90, 45), (0, 5), (5, 0), (1, 0), (0, 0), (7, 3), (12, 30), (250, 251)]
)
def test_mcnemar_p_is_the_exact_binomial_test(won, lost):
    assert cmp.mcnemar_p(won, lost) == pytest.approx(exact_two_sided(won, lost), rel=1e-9)


def test_mcnemar_p_of_known_cases():
    assert cmp.mcnemar_p(0, 5) == pytest.approx(2 / 32)
    assert cmp.mcnemar_p(0, 0) == 1.0
    assert cmp.mcnemar_p(90, 45) == pytest.approx(1.338e-4, rel=1e-3)


def paired_runs(outcomes, sizes):
    a = [record(i, x, n_logs=n) for i, ((x, _), n) in enumerate(zip(outcomes, sizes))]
    b = [record(i, y, n_logs=n) for i, ((_, y), n) in enumerate(zip(outcomes, sizes))]
    return [("a", a), ("b", b)]


@settings(max_examples=80, deadline=None)
@given(
    st.lists(st.tuples(st.booleans(), st.booleans()), min_size=1, max_size=200).flatmap(
        lambda o: st.tuples(
            st.just(o), st.lists(st.integers(2, 5), min_size=len(o), max_size=len(o))
        )
    )
)
def test_pairing_laws_over_random_outcomes(data):
    outcomes, sizes = data
    n = len(outcomes)
    result = cmp.compare(paired_runs(outcomes, sizes))
    (pair,) = result["pairs"]
    won, lost = pair["won"], pair["lost"]
    assert pair["both"] + pair["neither"] + won + lost == n
    assert pair["both"] == sum(x and y for x, y in outcomes)
    assert won == sum(y and not x for x, y in outcomes)
    a, b = result["runs"]
    assert a["success_rate"] == (pair["both"] + lost) / n
    assert b["success_rate"] == (pair["both"] + won) / n
    for s, entry in b["by_pile_size"].items():
        ys = [y for (_, y), m in zip(outcomes, sizes) if m == int(s)]
        assert (entry["episodes"], entry["successes"]) == (len(ys), sum(ys))
    assert result["pile_sizes"] == sorted(set(sizes))
    p = pair["mcnemar_p"]
    assert 0.0 <= p <= 1.0
    assert p == pytest.approx(exact_two_sided(won, lost), rel=1e-9)
    swapped = cmp.compare(paired_runs([(y, x) for x, y in outcomes], sizes))["pairs"][0]
    assert (swapped["won"], swapped["lost"]) == (lost, won)
    assert swapped["mcnemar_p"] == pytest.approx(p, rel=1e-12)
    if won == lost:
        assert p == 1.0


# refusals


def base_records(n=6):
    return [record(i, i % 2 == 0) for i in range(n)]


def test_refuses_a_different_pile_seed(tmp_path):
    a = write_run(tmp_path / "run-a", base_records())
    other = base_records()
    other[3]["pile_seed"] += 1
    b = write_run(tmp_path / "run-b", other)
    with pytest.raises(InvalidInput, match=r"run-a and run-b .*episode 3 has pile_seed"):
        cmp.load_runs([a, b])


def test_refuses_a_different_pile_size(tmp_path):
    a = write_run(tmp_path / "run-a", base_records())
    other = base_records()
    other[4]["n_logs"] = 5 if other[4]["n_logs"] != 5 else 4
    b = write_run(tmp_path / "run-b", other)
    with pytest.raises(InvalidInput, match=r"run-a and run-b .*episode 4 has n_logs"):
        cmp.load_runs([a, b])


@pytest.mark.parametrize("drop", [0, 2, 5])
def test_refuses_a_missing_episode(tmp_path, drop):
    a = write_run(tmp_path / "run-a", base_records())
    b = write_run(tmp_path / "run-b", [r for r in base_records() if r["episode"] != drop])
    with pytest.raises(InvalidInput, match=rf"episode {drop} is in run-a but not in run-b"):
        cmp.load_runs([a, b])
    with pytest.raises(InvalidInput, match=rf"episode {drop} is in run-a but not in run-b"):
        cmp.load_runs([b, a])


def test_refuses_an_extra_episode_in_a_later_run(tmp_path):
    a = write_run(tmp_path / "run-a", base_records(6))
    b = write_run(tmp_path / "run-b", base_records(6))
    c = write_run(tmp_path / "run-c", base_records(7))
    with pytest.raises(InvalidInput, match=r"run-a and run-c .*episode 6 is in run-c but not"):
        cmp.load_runs([a, b, c])


def runs_with_target_moved(tmp_path, dx, dy):
    """Two runs on the same piles, episode 2's target moved by (dx, dy) [m] in the second."""
    a = write_run(tmp_path / "run-a", base_records())
    other = base_records()
    other[2]["target_xy"] = [other[2]["target_xy"][0] + dx, other[2]["target_xy"][1] + dy]
    return a, write_run(tmp_path / "run-b", other)


@pytest.mark.parametrize(("dx", "dy"), [(0.0005, 0.0), (0.0, -0.0009), (0.0006, 0.0006)])
def test_accepts_target_positions_within_a_millimetre(tmp_path, dx, dy):
    a, b = runs_with_target_moved(tmp_path, dx, dy)
    assert [name for name, _ in cmp.load_runs([a, b])] == ["run-a", "run-b"]


@pytest.mark.parametrize(("dx", "dy"), [(0.002, 0.0), (0.0, -0.0011), (0.0008, 0.0008)])
def test_refuses_target_positions_further_apart(tmp_path, dx, dy):
    a, b = runs_with_target_moved(tmp_path, dx, dy)
    with pytest.raises(InvalidInput, match=r"run-a and run-b .*episode 2 has target_xy"):
        cmp.load_runs([a, b])


def test_refuses_a_missing_folder_and_a_folder_without_episodes(tmp_path):
    a = write_run(tmp_path / "run-a", base_records())
    with pytest.raises(InvalidInput, match="no-such-run"):
        cmp.load_runs([a, tmp_path / "no-such-run"])
    (tmp_path / "bare").mkdir()
    with pytest.raises(InvalidInput, match=r"bare/episodes.jsonl"):
        cmp.load_runs([a, tmp_path / "bare"])


def test_refuses_an_empty_file(tmp_path):
    a = write_run(tmp_path / "run-a", base_records())
    b = write_run(tmp_path / "run-b", [], extra_lines=["", "  "])
    with pytest.raises(InvalidInput, match=r"run-b/episodes.jsonl has no episodes"):
        cmp.load_runs([a, b])


@pytest.mark.parametrize(
    "bad",
    [
        '{"episode": 6, "pile_seed": 1, "n_lo',  # a torn line
        '{"episode": 6}',  # a record without its fields
        "[1, 2, 3]",
        json.dumps({**record(6, True), "success": "yes"}),
        json.dumps({**record(6, True), "target_xy": [1.0]}),
    ],
)
def test_refuses_a_malformed_line_naming_file_and_line(tmp_path, bad):
    recs = base_records()
    lines = [json.dumps(r) for r in recs[:3]] + ["", bad] + [json.dumps(r) for r in recs[3:]]
    folder = tmp_path / "run-b"
    folder.mkdir()
    (folder / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    a = write_run(tmp_path / "run-a", base_records())
    with pytest.raises(InvalidInput, match=r"run-b/episodes.jsonl:5 "):
        cmp.load_runs([a, folder])


def test_refuses_a_repeated_episode(tmp_path):
    recs = base_records()
    b = write_run(tmp_path / "run-b", recs + [recs[1]])
    with pytest.raises(InvalidInput, match=r"run-b/episodes.jsonl:7 repeats episode 1"):
        cmp.read_run(b)


def test_runs_of_one_name_are_told_apart_by_their_paths(tmp_path):
    a = write_run(tmp_path / "x" / "eval", base_records())
    b = write_run(tmp_path / "y" / "eval", base_records())
    names = [name for name, _ in cmp.load_runs([a, b])]
    assert names == [str(a), str(b)]


def test_compare_refuses_a_single_run(tmp_path):
    with pytest.raises(InvalidInput, match="two runs"):
        cmp.compare([("a", base_records())])


# the command


def parser():
    p = argparse.ArgumentParser(prog="craneassist compare")
    cmp.configure(p)
    return p


def test_cli_with_one_run_exits_2_naming_run(tmp_path, capsys):
    a = write_run(tmp_path / "run-a", base_records())
    with pytest.raises(SystemExit) as exc:
        parser().parse_args([str(a)])
    assert exc.value.code == 2
    assert "RUN" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        parser().parse_args([])
    assert exc.value.code == 2


def test_cli_prints_and_writes_the_tables_and_the_figure(tmp_path, capsys):
    a, b = hand_made(tmp_path)
    c = write_run(tmp_path / "third-run", [record(i, True) for i in range(8)])
    md, png = tmp_path / "out" / "cmp.md", tmp_path / "fig" / "cmp.png"
    args = parser().parse_args([str(a), str(b), str(c), "--out", str(md), "--plot", str(png)])
    assert cmp.run(args) == 0
    out = capsys.readouterr().out
    for name in ("base-run", "other-run", "third-run"):
        assert name in out
    assert md.read_text() == out
    assert "| third-run | +37.5 pp | 5 | 0 | 3 | 0 | 0.250 |" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 10_000


def test_cli_bad_run_raises_invalid_input_naming_it(tmp_path):
    a = write_run(tmp_path / "run-a", base_records())
    args = parser().parse_args([str(a), str(tmp_path / "missing-run")])
    with pytest.raises(InvalidInput, match="missing-run"):
        cmp.run(args)
