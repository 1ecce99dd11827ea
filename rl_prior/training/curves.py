"""A run's training curves: the scalars it logged against the step, one panel per ``TRAINING_PANELS`` entry
it logged: the reward, the periodic held-out evaluation (FLE; meanADE, minADE and point ADE), the loss; from
the run's CSV logs (``<run>/logs/scalars/<name>.csv``), else its checkpoint's history. A run without the
held-out scalars gets a note in their place. ``rl-prior evaluate`` writes them to
``<run>/figures/training_curves.png``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rl_prior.metrics.figure import panel_figure, save_figure
from rl_prior.training.checkpoint import CHECKPOINT, load_checkpoint

if TYPE_CHECKING:
    from matplotlib.figure import Figure

TRAINING_PANELS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("reward (reward_mean)", ("reward_mean",)),
    ("held-out FLE, all moving actors (%)", ("eval_fle",)),
    ("held-out ADE, all moving actors (m)", ("eval_mean_ade", "eval_min_ade", "eval_point_ade")),
    ("loss", ("loss",)),
)
"""``(title, scalars)`` of each panel of ``plot_training_curves``, in order; a panel is drawn when the run
logged any of its scalars (one line each)."""
HELD_OUT_SCALARS = ("eval_fle", "eval_mean_ade", "eval_min_ade", "eval_point_ade")
"""The periodic held-out evaluation the training loop logs; without them the figure says so."""
TrainingSeries = dict[str, np.ndarray]
"""Scalar name -> ``[N, 2]`` rows of (step, value), in step order."""


def training_series(history: Mapping[str, Any] | Sequence[Mapping[str, float]]) -> TrainingSeries:
    """A run's logged scalars as ``TrainingSeries``: from ``name -> [(step, value), ...]``, or from the
    checkpoint's history (one dict per logged step, with its ``"step"``; a scalar absent from a row was not
    logged at that step)."""
    if isinstance(history, Mapping):
        out = {name: np.asarray(rows, dtype=np.float64).reshape(-1, 2) for name, rows in history.items()}
    else:
        out = {}
        for row in history:
            if "step" not in row:
                raise ValueError(f"training history: a row without its step: {sorted(row)}")
            for name, value in row.items():
                if name != "step":
                    out.setdefault(name, []).append((float(row["step"]), float(value)))
        out = {name: np.asarray(rows, dtype=np.float64) for name, rows in out.items()}
    return {name: rows[np.argsort(rows[:, 0], kind="stable")] for name, rows in out.items() if len(rows)}


def read_training_series(run_dir: str | Path) -> TrainingSeries:
    """The scalars a run logged: its CSV logs (``<run>/logs/scalars/<name>.csv``, rows ``step,value``), else the
    history of its checkpoint (a run with ``logger=none``); empty when it has neither."""
    folder = Path(run_dir) / "logs" / "scalars"
    files = sorted(folder.glob("*.csv")) if folder.is_dir() else []
    if files:
        return training_series({f.stem: np.loadtxt(f, delimiter=",", ndmin=2) for f in files})
    state = load_checkpoint(Path(run_dir) / CHECKPOINT)
    return training_series(state["history"]) if state is not None else {}


def training_figure(series: TrainingSeries, title: str = "") -> Figure | None:
    """One panel per ``TRAINING_PANELS`` entry with a logged scalar; a note panel in place of the held-out
    ones when none of ``HELD_OUT_SCALARS`` was logged; None when no panel has data."""
    panels = [(t, [n for n in names if n in series]) for t, names in TRAINING_PANELS]
    panels = [(t, names) for t, names in panels if names]
    if not panels:
        return None
    held_out = any(n in series for n in HELD_OUT_SCALARS)
    fig, axes = panel_figure(len(panels) + (not held_out))
    for ax, (panel, names) in zip(axes, panels, strict=False):
        for name in names:
            ax.plot(series[name][:, 0], series[name][:, 1], "-o", ms=2, label=name)
        ax.set_xlabel("step")
        ax.set_title(panel, fontsize=9)
        ax.set_box_aspect(1)
        if len(names) > 1:
            ax.legend(fontsize=7)
    if not held_out:
        note = axes[-1]
        note.set_axis_off()
        note.set_title("held-out evaluation", fontsize=9)
        text = "not logged by this run:\n" + "\n".join(HELD_OUT_SCALARS)
        note.text(0.5, 0.5, text, ha="center", va="center", fontsize=9, transform=note.transAxes)
    fig.suptitle(title, fontsize=10)
    return fig


def plot_training_curves(run_dir: str | Path, path: str | Path) -> Path | None:
    """``training_figure`` of the scalars a run logged (``read_training_series``) to ``path``; None when it
    logged none of ``TRAINING_PANELS``."""
    fig = training_figure(read_training_series(run_dir), "/".join(Path(run_dir).parts[-2:]))
    return None if fig is None else save_figure(fig, path)
