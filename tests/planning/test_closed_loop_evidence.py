"""``benchmarks/closed_loop_evidence.py`` on a tiny run (real SUMO, the small test layout): it drives every
row in both modes, and a run killed mid-write resumes from its log, driving only what is missing."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "closed_loop_evidence.py"


def evidence_module():  # noqa: ANN201
    spec = importlib.util.spec_from_file_location("closed_loop_evidence", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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
    rows = {(r["mode"], r["row"]) for r in map(json.loads, lines)}
    names = [EXPERT_ROW, f"prior ({run})", f"mtp_only ({run})", "constant_velocity", "lane_constant_velocity"]
    assert rows == {(m, n) for m in ("reactive", "non-reactive") for n in [*names, PRIVILEGED_ROW]}
    assert len(lines) == len(rows)
    first = json.loads((out / "summary.json").read_text())
    assert first["reactive"]["episodes"] == 1 and first["reactive"]["seconds_per_episode"] > 0
    assert "seconds per episode per row" in capsys.readouterr().out
    assert all((out / f"closed_loop_frontier_{m}.png").stat().st_size > 10_000 for m in ("reactive", "non-reactive"))
    # killed while writing the last row: two whole rows lost and a torn line
    log.write_text("\n".join(lines[:-2]) + "\n" + lines[-2][:20])
    assert evidence.main(argv) == 0
    again = log.read_text().splitlines()
    assert again[:-2] == lines[:-2] and len(again) == len(lines)  # only the two missing rows driven again
    for a, b in zip(again[-2:], lines[-2:], strict=True):  # bit for bit the same episodes (but their seconds)
        ma, mb = json.loads(a)["metrics"], json.loads(b)["metrics"]
        ma.pop("wall_s"), mb.pop("wall_s")
        assert ma == mb
    assert json.loads((out / "summary.json").read_text())["reactive"]["rows"] == first["reactive"]["rows"]
    assert evidence.main([*argv, "--report"]) == 0 and log.read_text().splitlines() == again  # drives nothing
    with pytest.raises(SystemExit, match="holds a log made with"):
        evidence.main([*argv[:-2], "--duration", "2.0", "--out", str(out)])
