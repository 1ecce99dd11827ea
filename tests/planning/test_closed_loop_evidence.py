"""``benchmarks/closed_loop_evidence.py`` on a tiny run (real SUMO, the small test layout): it drives every
row in both modes, and a run killed mid-write resumes from its log, driving only what is missing."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from benchmark_scripts import load_script


def evidence_module():  # noqa: ANN201
    return load_script("closed_loop_evidence")


def tiny_reactive_evidence(tiny_config, tmp_path):  # noqa: ANN001, ANN201
    """The script's module, its ``--out`` and the argv of a tiny mtp_only run on scenarios 2-3, reactive."""
    from rl_prior.training.loop import train

    evidence = evidence_module()
    torch.set_num_threads(1)
    cfg = tiny_config("experiment=mtp_only", "optim.steps=2", "evaluate=false")
    train(cfg)
    out = tmp_path / "evidence"
    argv = ["--runs", f"mtp_only={cfg.run_dir}", "--prior", "mtp_only", "--scenarios", "2:2", "--duration", "1.0",
            "--samples", "4", "--progress-weights", "0.2", "--modes", "reactive", "--out", str(out)]  # fmt: skip
    return evidence, out, argv


def test_the_evidence_script_drives_every_row_and_resumes_from_its_log(tiny_config, tmp_path, capsys) -> None:
    from rl_prior.drive import EXPERT_ROW, PRIVILEGED_ROW
    from rl_prior.training.loop import train

    evidence = evidence_module()
    torch.set_num_threads(1)
    cfg = tiny_config("experiment=mtp_only", "optim.steps=2", "evaluate=false")
    train(cfg)
    run, out = cfg.run_dir, tmp_path / "evidence"
    argv = ["--runs", f"prior={run}", f"mtp_only={run}", "--prior", "prior", "--scenarios", "2:1", "--duration",
            "1.0", "--samples", "4", "--progress-weights", "0.2", "--out", str(out)]  # fmt: skip
    assert evidence.main(argv) == 0
    log = out / "episodes.jsonl"
    lines = log.read_text().splitlines()
    rows = {(r["mode"], r["row"]) for r in map(json.loads, lines) if "row" in r}
    names = [EXPERT_ROW, f"prior ({run})", f"mtp_only ({run})", "constant_velocity", "lane_constant_velocity"]
    assert rows == {(m, n) for m in ("reactive", "non-reactive") for n in [*names, PRIVILEGED_ROW]}
    assert len(lines) == len(rows) + 4  # and each mode's scenario begun and ended
    first = json.loads((out / "summary.json").read_text())
    assert first["reactive"]["episodes"] == 1 and first["reactive"]["seconds_per_episode"] > 0
    assert "seconds per episode per row" in capsys.readouterr().out
    assert all((out / f"closed_loop_frontier_{m}.png").stat().st_size > 10_000 for m in ("reactive", "non-reactive"))
    # killed while writing the last row: two whole rows lost and a torn line (the end marker after them too)
    log.write_text("\n".join(lines[:-3]) + "\n" + lines[-3][:20])
    assert evidence.main(argv) == 0
    again = log.read_text().splitlines()
    assert again[:-4] == lines[:-3]  # begun again, only the two missing rows driven again, ended
    assert json.loads(again[-4])["begun"] is True and json.loads(again[-1])["begun"] is False
    for a, b in zip(again[-3:-1], lines[-3:-1], strict=True):  # bit for bit the same episodes (but their seconds)
        ma, mb = json.loads(a)["metrics"], json.loads(b)["metrics"]
        ma.pop("wall_s"), mb.pop("wall_s")
        assert ma == mb
    assert json.loads((out / "summary.json").read_text())["reactive"]["rows"] == first["reactive"]["rows"]
    assert evidence.main([*argv, "--report"]) == 0 and log.read_text().splitlines() == again  # drives nothing
    with pytest.raises(SystemExit, match="holds a log made with"):
        evidence.main([*argv[:-2], "--duration", "2.0", "--out", str(out)])
    with pytest.raises(SystemExit, match="holds a log made with"):  # another first scenario
        evidence.main([*argv[:6], "3:1", *argv[7:]])
    assert evidence.main([*argv[:6], "2:2", *argv[7:]]) == 0  # extended by scenario 3: 2's rows kept, 3 driven
    extended = log.read_text().splitlines()
    assert extended[: len(again)] == again and json.loads((out / "config.json").read_text())["scenarios"] == [2, 2]
    assert {json.loads(r)["scenario"] for r in extended[len(again) :]} == {3}


def test_the_report_compares_the_prior_over_seeds_at_equal_progress(tmp_path, capsys) -> None:
    """Two seeds per row, two weights, two episodes, written as the log would hold them: the prior's at-fault
    rate at the reference progress (its own, weight 0.2) is the mean over its seeds, against mtp_only's."""
    import argparse

    from rl_prior.drive import EXPERT_ROW

    evidence = evidence_module()
    at_fault = {"prior (a)": [0, 1], "prior (b)": [0, 0], "mtp_only (c)": [1, 1], "mtp_only (d)": [0, 1]}
    log = evidence.EpisodeLog(tmp_path / "episodes.jsonl")
    for n in (0, 1):
        expert = {"scenario": n, "progress": 20.0, "at_fault_collision": 0.0, "wall_s": 1.0}
        log.append({"mode": "reactive", "scenario": n, "row": EXPERT_ROW, "progress_weight": None, "metrics": expert})
        for row, values in at_fault.items():
            for w, progress in ((0.05, 10.0), (0.2, 20.0)):
                metrics = {"scenario": n, "progress": progress, "at_fault_collision": float(values[n] * (w == 0.2)),
                           "collision": 0.0, "score": 1.0, "wall_s": 2.0}  # fmt: skip
                log.append({"mode": "reactive", "scenario": n, "row": row, "progress_weight": w, "metrics": metrics})
    log.close()
    log = evidence.EpisodeLog(tmp_path / "episodes.jsonl")  # read back
    keys = [(EXPERT_ROW, None), *((row, w) for row in at_fault for w in (0.05, 0.2))]
    labels = {"prior": ["prior (a)", "prior (b)"], "mtp_only": ["mtp_only (c)", "mtp_only (d)"]}
    args = argparse.Namespace(reference="prior", prior="prior", baseline="mtp_only", episodes=1000, out=str(tmp_path))
    result = evidence.report(log, "reactive", [0, 1], keys, labels, args)
    log.close()
    assert result["episodes"] == 2 and result["reference_progress"] == 20.0
    assert result["at_fault_equal_progress"]["prior"] == [50.0, 0.0]
    assert result["prior_change_pct"] == pytest.approx(100 * (0.25 / 0.75 - 1))
    assert result["rows"]["prior (over 2 seeds)"]["at_fault_collision_equal_progress"] == pytest.approx(0.25)
    assert result["seconds_per_episode"] == pytest.approx(1.0 + 4 * 2 * 2.0)  # the expert, 4 runs x 2 weights
    assert "-66.7 % at-fault collisions (meets the paper's -17 %)" in capsys.readouterr().out


def test_shards_drive_their_own_scenarios_into_their_own_logs_and_report_them_all(tiny_config, tmp_path) -> None:
    """``--shard 1/2`` of scenarios 2-3 drives scenario 3 only, into its own file; the report of either shard
    (and a plain ``--report``) reads both files; a torn line in another shard's file is skipped, not cut."""
    evidence, out, argv = tiny_reactive_evidence(tiny_config, tmp_path)
    assert evidence.main([*argv, "--shard", "1/2"]) == 0
    assert not (out / "episodes.jsonl").exists()
    mine = (out / "episodes-shard-1-of-2.jsonl").read_text()
    assert {json.loads(line)["scenario"] for line in mine.splitlines()} == {3}
    assert json.loads((out / "summary.json").read_text())["reactive"]["episodes"] == 1
    other = out / "episodes-shard-0-of-2.jsonl"
    other.write_text(mine.replace('"scenario": 3', '"scenario": 2') + '{"mode": "react')  # a writer mid-line
    assert evidence.main([*argv, "--report"]) == 0
    assert json.loads((out / "summary.json").read_text())["reactive"]["episodes"] == 2
    assert other.read_text().endswith('{"mode": "react')  # another writer's file is never truncated
    assert not (out / "episodes.jsonl").exists()  # a report writes no log
    with pytest.raises(SystemExit):
        evidence.main([*argv, "--shard", "2/2"])


def test_a_scenario_begun_and_never_ended_is_the_one_a_crash_took(tmp_path) -> None:
    """A SUMO segfault ends the process between a scenario's begun and ended markers: the log's next reader
    names it (its own file's only: another shard's scenario in flight is that shard's, still running)."""
    evidence = evidence_module()
    row = {"mode": "reactive", "scenario": 7, "row": "expert", "progress_weight": None, "metrics": {"progress": 1.0}}
    lines = [
        {"mode": "reactive", "scenario": 6, "begun": True},
        {"mode": "reactive", "scenario": 6, "begun": False},
        {"mode": "reactive", "scenario": 7, "begun": True},
        row,
    ]
    own, other = tmp_path / "episodes-shard-0-of-2.jsonl", tmp_path / "episodes-shard-1-of-2.jsonl"
    own.write_text("".join(json.dumps(r) + "\n" for r in lines))
    other.write_text(json.dumps({"mode": "reactive", "scenario": 8, "begun": True}) + "\n")
    log = evidence.EpisodeLog(own, [own, other])
    assert log.crashed() == ("reactive", 7) and log.done[("reactive", 7)] == {("expert", None): {"progress": 1.0}}
    log.append({"mode": "reactive", "scenario": 7, "begun": False})
    log.close()
    assert evidence.EpisodeLog(own, [own, other]).crashed() is None
    assert evidence.EpisodeLog(other, [own, other]).crashed() == ("reactive", 8)


def test_skip_crashed_skips_the_scenario_a_crash_left_and_the_report_counts_it(tiny_config, tmp_path, capsys) -> None:
    evidence, out, argv = tiny_reactive_evidence(tiny_config, tmp_path)
    out.mkdir()
    (out / "episodes.jsonl").write_text(json.dumps({"mode": "reactive", "scenario": 2, "begun": True}) + "\n")
    assert evidence.main([*argv, "--skip-crashed"]) == 0
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert records[1]["scenario"] == 2 and records[1]["skipped"].startswith(evidence.CRASHED)
    assert {r["scenario"] for r in records if "row" in r} == {3}  # 2 not driven again
    assert "(0 SUMO could not start, 1 SUMO crashed in)" in capsys.readouterr().out


def test_shard_parses_i_of_n() -> None:
    evidence = evidence_module()
    assert evidence.shard("0/2") == (0, 2)
    import argparse

    for bad in ("2/2", "-1/2", "a/b", "3"):
        with pytest.raises(argparse.ArgumentTypeError):
            evidence.shard(bad)


def test_split_seeds_gives_each_scenario_one_run_of_each_label_and_every_unlabelled_row() -> None:
    evidence = evidence_module()
    keys = [("expert", None), ("p (a)", 0.2), ("p (b)", 0.2), ("m (c)", 0.2), ("m (d)", 0.2), ("cv", 0.2)]
    labels = {"p": ["p (a)", "p (b)"], "m": ["m (c)", "m (d)"]}
    assert evidence.rows_due(keys, labels, 3, split_seeds=False) == keys
    assert evidence.rows_due(keys, labels, 0, split_seeds=True) == [keys[0], keys[1], keys[3], keys[5]]
    assert evidence.rows_due(keys, labels, 1, split_seeds=True) == [keys[0], keys[2], keys[4], keys[5]]
    assert evidence.rows_due(keys, labels, 2, split_seeds=True) == evidence.rows_due(keys, labels, 0, True)


def test_the_split_seeds_report_reads_each_seed_on_its_own_scenarios(tmp_path) -> None:
    """Four scenarios, two seeds per label, each seed on every other scenario: each run's rows hold its own two
    episodes, the label's rate over seeds is the mean of its seeds', and a scenario is complete when the rows
    due there are (the other seed's rows are never asked for)."""
    import argparse

    from rl_prior.drive import EXPERT_ROW

    evidence = evidence_module()
    at_fault = {"prior (a)": [1, None, 0, None], "prior (b)": [None, 0, None, 0],
                "mtp_only (c)": [1, None, 1, None], "mtp_only (d)": [None, 1, None, 0]}  # fmt: skip
    log = evidence.EpisodeLog(tmp_path / "episodes.jsonl")
    for n in range(4):
        expert = {"scenario": n, "progress": 20.0, "at_fault_collision": 0.0, "wall_s": 1.0}
        log.append({"mode": "reactive", "scenario": n, "row": EXPERT_ROW, "progress_weight": None, "metrics": expert})
        for row, values in at_fault.items():
            if values[n] is not None:
                metrics = {"scenario": n, "progress": 20.0, "at_fault_collision": float(values[n]), "collision": 0.0,
                           "score": 1.0, "wall_s": 2.0}  # fmt: skip
                log.append({"mode": "reactive", "scenario": n, "row": row, "progress_weight": 0.2, "metrics": metrics})
    log.close()
    log = evidence.EpisodeLog(tmp_path / "episodes.jsonl")
    keys = [(EXPERT_ROW, None), *((row, 0.2) for row in at_fault)]
    labels = {"prior": ["prior (a)", "prior (b)"], "mtp_only": ["mtp_only (c)", "mtp_only (d)"]}
    args = argparse.Namespace(reference="prior", prior="prior", baseline="mtp_only", episodes=1000, out=str(tmp_path),
                              split_seeds=True)  # fmt: skip
    due = {n: evidence.rows_due(keys, labels, n, split_seeds=True) for n in range(4)}
    assert evidence.report(log, "reactive", [0, 1, 2, 3], keys, labels, args) == {}  # every row everywhere: none
    result = evidence.report(log, "reactive", [0, 1, 2, 3], keys, labels, args, due)
    log.close()
    assert result["episodes"] == 4
    assert result["rows"]["prior (a)"]["at_fault_collision"] == pytest.approx(0.5)
    assert result["rows"]["prior (b)"]["at_fault_collision"] == 0.0
    assert result["at_fault_equal_progress"]["prior"] == [50.0, 0.0]
    assert result["at_fault_equal_progress"]["mtp_only"] == [100.0, 50.0]
    assert result["prior_change_pct"] == pytest.approx(100 * (0.25 / 0.75 - 1))
    assert result["seconds_per_episode"] == pytest.approx(1.0 + 2 * 2.0)  # the expert and one run of each label
    paired = result["paired_equal_progress"]["at_fault_collision"]  # seeds a-c on 0, 2 and b-d on 1, 3
    assert paired["pairs"] == 4 and paired["difference"] == pytest.approx(-0.5)
    assert paired["only_a"] == 0.0 and paired["only_b"] == 2.0


def test_the_evidence_script_splits_seeds_and_sweeps_only_the_trained_rows(tiny_config, tmp_path) -> None:
    """Two runs of one label on scenarios 2-3 with ``--split-seeds --sweep-trained-only``: scenario 2 is driven
    by the first run only, 3 by the second, each at both weights; the baselines at the default weight only."""
    import shutil

    from rl_prior.drive import EXPERT_ROW, PRIVILEGED_ROW
    from rl_prior.training.loop import train

    evidence = evidence_module()
    torch.set_num_threads(1)
    cfg = tiny_config("experiment=mtp_only", "optim.steps=2", "evaluate=false")
    train(cfg)
    a, b = Path(cfg.run_dir), tmp_path / "second"
    shutil.copytree(a, b)
    out = tmp_path / "evidence"
    argv = ["--runs", f"prior={a}", f"prior={b}", "--prior", "prior", "--scenarios", "2:2", "--duration", "1.0",
            "--samples", "4", "--progress-weights", "0.05", "0.2", "--modes", "reactive", "--split-seeds",
            "--sweep-trained-only", "--out", str(out)]  # fmt: skip
    assert evidence.main(argv) == 0
    records = [r for r in map(json.loads, (out / "episodes.jsonl").open()) if "row" in r]
    driven = {(r["scenario"], r["row"], r["progress_weight"]) for r in records}
    fixed = {(n, row, 0.2) for n in (2, 3) for row in ("constant_velocity", "lane_constant_velocity", PRIVILEGED_ROW)}
    runs = {(2, f"prior ({a})", w) for w in (0.05, 0.2)} | {(3, f"prior ({b})", w) for w in (0.05, 0.2)}
    assert driven == {(2, EXPERT_ROW, None), (3, EXPERT_ROW, None)} | fixed | runs
    summary = json.loads((out / "summary.json").read_text())["reactive"]
    assert summary["episodes"] == 2 and summary["rows"][f"prior ({a})"]["count/progress"] == 1
    assert json.loads((out / "config.json").read_text())["split_seeds"] is True
