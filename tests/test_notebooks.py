"""The notebooks run top to bottom (their own assertions included) and write their figures; the study on the
trained model writes its results, checked here."""

from __future__ import annotations

import json
import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

REPO = Path(__file__).parent.parent
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))
FIGURES = {
    "estimator_variance": "estimator_variance.png",
    "estimator_variance_trained": "estimator_variance_trained.png",
}


def check_trained_study(folder: Path) -> None:
    """The estimators on the trained model's held-out batch, at the notebook's own (small) parameters: the
    unbiased leave-one-out options' variance falls with every step in S, leave-one-out has less than half the
    variance of no baseline from S = 8 on, no unbiased option shows a bias beyond 4 standard errors, and the
    plain mean baseline's bias is within 4 of them of its -1/S."""
    results = json.loads((folder / "estimator_variance_trained.json").read_text())
    rows = {(r["option"], r["num_samples"]): r for r in results["rows"]}
    sizes = results["parameters"]["sample_sizes"]
    assert len(sizes) >= 3 and results["reference"]["noise"] < 0.5
    for estimator in ("trajectory", "waypoint"):
        loo = [rows[f"{estimator}/leave_one_out", s]["variance"] for s in sizes]
        assert all(a > b for a, b in zip(loo, loo[1:], strict=False)), (estimator, loo)
        for s in sizes:
            if s >= 8:
                none = rows[f"{estimator}/none", s]["variance"]
                # the reduction is the rewards' mean against their spread: measured 4.9-5.5x (trajectory) and
                # 2.9-2.95x (waypoint) for S = 8..64 with the default model on this data; at least 2x is claimed
                assert rows[f"{estimator}/leave_one_out", s]["variance"] < none / 2, (estimator, s)
    for (name, s), r in rows.items():
        if r["unbiased"]:
            assert abs(r["bias_z"]) < 4, (name, s, r["bias"], r["bias_se"])
        elif name.endswith("/mean"):  # without Rao-Blackwell: exactly (S-1)/S of the gradient
            assert abs(r["bias"] + 1 / s) < 4 * r["bias_se"], (name, s, r["bias"], r["bias_se"])


CHECKS = {"estimator_variance_trained": check_trained_study}


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes(path, tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    if path.stem in FIGURES:
        assert (tmp_path / FIGURES[path.stem]).stat().st_size > 10_000
    if path.stem in CHECKS:
        CHECKS[path.stem](tmp_path)
