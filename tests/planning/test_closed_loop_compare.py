"""``benchmarks/closed_loop_compare.py`` on two small logs written here: rows read on the scenarios both
logs finished, counts, progress and the paired change of the at-fault rate in closed form."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from benchmark_scripts import load_script


def compare_module():  # noqa: ANN201
    return load_script("closed_loop_compare")


def write_log(out: Path, faults: dict[int, float], progress: float) -> None:
    out.mkdir()
    lines = [{"mode": "reactive", "scenario": 0, "begun": True}]
    for n, fault in faults.items():
        metrics = {"at_fault_collision": fault, "at_fault_vehicle_collision": fault, "progress": progress}
        lines.append(
            {"mode": "reactive", "scenario": n, "row": "privileged", "progress_weight": 0.2, "metrics": metrics}
        )
    (out / "episodes-shard-0-of-1.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines) + '{"torn')


def test_two_logs_are_compared_on_the_scenarios_both_hold(tmp_path, capsys) -> None:
    compare = compare_module()
    write_log(tmp_path / "a", {0: 1.0, 1: 1.0, 2: 0.0, 3: 0.0, 9: 1.0}, 40.0)  # 9: only before
    write_log(tmp_path / "b", {0: 1.0, 1: 0.0, 2: 0.0, 3: 0.0}, 50.0)
    (row,) = compare.compare(tmp_path / "a", tmp_path / "b")
    assert row["episodes"] == 4 and row["at_fault_collision before"] == 2 and row["at_fault_collision after"] == 1
    assert row["progress before"] == 40.0 and row["progress after"] == 50.0
    # differences in points: 0, -100, 0, 0: mean -25, sample sd 50, s.e. 25
    change, se = row["change"]
    assert change == -25.0 and math.isclose(se, 25.0)
    assert compare.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    assert "| privileged | 0.2 | 4 | 2 (2) -> 1 (1) of 4 | -25.00 +- 25.00 | 40.0 -> 50.0 |" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no episodes"):
        compare.compare(tmp_path / "a", tmp_path / "missing")
