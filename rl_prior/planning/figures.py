"""The planning figures, PNG with matplotlib's Agg canvas, in the SDV frame (forward up, left to the left):

- ``plot_scene_forecasts``: the paper's Fig. 5 view: the map (vehicle lanes grey, lanes under a red light
  pink) with every actor's forecast samples coloured by time, the ground truth in black, the SDV's box;
- ``plot_plan_comparison``: the paper's Fig. 6: two forecasters side by side on one scene, each with its
  samples, the chosen plan (thick blue), the SDV's logged path (dashed green) and a red cross where the plan
  collides with an actor's ground truth, labelled with its ``CollisionKind``;
- ``plot_training_curves``: the training curves of a run against the step, one panel per ``TRAINING_PANELS``
  entry it logged: the reward, the periodic held-out evaluation (FLE; meanADE, minADE and point ADE), the
  loss; from the run's CSV logs (``<run>/logs/scalars/<name>.csv``), else its checkpoint's history. A run
  without the held-out scalars gets a note in their place;
- ``plot_progress_frontier``: every row's progress frontier (``rl_prior.planning.frontier``): collision,
  at-fault collision and L2 at 5 s against progress at 5 s, one point per swept progress weight, the
  planner's own weight starred, the compared progress dashed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from rl_prior.planning.collision import box_corners
from rl_prior.planning.evaluate import SceneRecord
from rl_prior.planning.frontier import PROGRESS_KEY, WEIGHT_KEY, FrontierPoint
from rl_prior.planning.metrics import AT_FAULT, CollisionKind, collision_events

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.colors import Colormap, Normalize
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


def _figure(ncols: int) -> tuple[Figure, list[Axes]]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.6 * ncols, 6.4), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, [fig.add_subplot(1, ncols, i + 1) for i in range(ncols)]


def _draw_map(ax: Axes, record: SceneRecord) -> None:
    scene = record.scene
    g = scene.grid
    image = np.ones((*g.shape, 3))
    image[scene.drivable.numpy()] = (0.85, 0.85, 0.85)
    image[scene.red.numpy()] = (1.0, 0.8, 0.8)
    ax.imshow(image, origin="lower", extent=(g.y_min, g.y_max, g.x_min, g.x_max), interpolation="nearest")


def _draw_box(ax: Axes, box: torch.Tensor, **style: Any) -> None:
    c = box_corners(box.double()).numpy()
    c = np.concatenate([c, c[:1]])
    ax.plot(c[:, 1], c[:, 0], **style)


def _draw_samples(ax: Axes, record: SceneRecord, norm: Normalize, cmap: Colormap) -> None:
    from matplotlib.collections import LineCollection

    obs = record.obstacles
    T = obs.boxes.shape[2]
    times = np.arange(T) * record.scene.dt
    for a in range(obs.boxes.shape[1]):
        if obs.forecast[a]:
            ys = obs.boxes[:, a, :, :2].numpy()  # [S, T, 2]
            seg = np.stack([ys[:, :-1, ::-1], ys[:, 1:, ::-1]], 2).reshape(-1, 2, 2)
            mid = np.tile(0.5 * (times[:-1] + times[1:]), ys.shape[0])
            ax.add_collection(LineCollection(seg, colors=cmap(norm(mid)), linewidths=0.6, alpha=0.5))
        truth_row = int(obs.actor[a])
        valid = record.scene.actor_valid[truth_row].numpy()
        truth = record.scene.actor_boxes[truth_row, :, :2].numpy()[valid]
        ax.plot(truth[:, 1], truth[:, 0], "-", color="black", lw=1.0)
        if valid[0]:
            _draw_box(ax, record.scene.actor_boxes[truth_row, 0], color="black", lw=0.8)


def _finish(ax: Axes, record: SceneRecord, title: str) -> None:
    xy = record.plan.proposals.xy
    lo = min(float(xy[..., 0].min()), -10.0) - 10.0
    hi = max(float(xy[..., 0].max()), 30.0) + 10.0
    half = 0.5 * (hi - lo)
    ax.set_ylim(lo, hi)
    ax.set_xlim(half, -half)
    ax.set_aspect("equal")
    ax.set_xlabel("y (m, SDV frame, left positive)")
    ax.set_ylabel("x (m, SDV frame, forward)")
    ax.set_title(title, fontsize=9)


def plot_scene_forecasts(record: SceneRecord, path: str | Path, title: str = "") -> Path:
    """Fig. 5: every actor's samples on the map, time as colour, ground truth in black (module docstring)."""
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    fig, (ax,) = _figure(1)
    T = record.obstacles.boxes.shape[2]
    norm, cmap = Normalize(0.0, (T - 1) * record.scene.dt), colormaps["rainbow"]
    _draw_map(ax, record)
    _draw_samples(ax, record, norm, cmap)
    _draw_box(ax, record.plan.proposals.boxes(*record.scene.sdv_size)[0, 0], color="tab:blue", lw=1.5)
    _finish(ax, record, title or f"{record.scene.scenario_id} @ step {record.scene.time_index}")
    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, label="time into the future (s)", shrink=0.7)
    return _save(fig, path)


def plot_plan_comparison(records: Sequence[SceneRecord], names: Sequence[str], path: str | Path) -> Path:
    """Fig. 6: the same scene planned with each forecaster's samples, side by side (module docstring)."""
    from matplotlib import colormaps
    from matplotlib.colors import Normalize

    fig, axes = _figure(len(records))
    for ax, record, name in zip(axes, records, names, strict=True):
        T = record.obstacles.boxes.shape[2]
        norm, cmap = Normalize(0.0, (T - 1) * record.scene.dt), colormaps["rainbow"]
        _draw_map(ax, record)
        _draw_samples(ax, record, norm, cmap)
        logged = record.scene.sdv_logged[record.scene.sdv_logged_valid].numpy()
        ax.plot(logged[:, 1], logged[:, 0], "--", color="tab:green", lw=2.0, label="SDV logged", zorder=5)
        _draw_box(ax, record.plan.proposals.boxes(*record.scene.sdv_size)[0, 0], color="tab:blue", lw=1.5)
        plan = record.plan.xy.numpy()
        ax.plot(plan[:, 1], plan[:, 0], "-o", color="tab:blue", lw=2.5, ms=3, label="plan")
        for a, t, kind in collision_events(record.scene, record.plan.xy, record.plan.heading).tolist():
            box = record.scene.actor_boxes[a, t]
            fault = "at fault" if kind in AT_FAULT else "not at fault"
            _draw_box(ax, box, color="red", lw=2.0)
            ax.plot(
                [float(box[1])],
                [float(box[0])],
                "x",
                color="red",
                ms=14,
                mew=3,
                label=f"{CollisionKind(kind).name.lower()} collision at {t * record.scene.dt:.1f} s ({fault})",
            )
        m = record.metrics
        title = f"{name}: collision {m['collision']:.0f} (at fault {m['at_fault_collision']:.0f})"
        _finish(ax, record, f"{title}, progress {m['progress_5s']:.1f} m")
        ax.legend(loc="lower left", fontsize=7)
    return _save(fig, path)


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
    from rl_prior.training.checkpoint import CHECKPOINT, load_checkpoint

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
    fig, axes = _figure(len(panels) + (not held_out))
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
    return None if fig is None else _save(fig, path)


FRONTIER_PANELS = (
    ("collision up to 5 s (%)", "planning_collision/all", 100.0),
    ("at-fault collision up to 5 s (%)", "planning_at_fault_collision/all", 100.0),
    ("L2 to the logged SDV at 5 s (m)", "planning_l2_5s/all", 1.0),
)
"""``(title, key, scale)`` of each panel of ``frontier_figure``, against progress at 5 s."""


def frontier_figure(
    frontiers: Mapping[str, Sequence[FrontierPoint]],
    default_weight: float,
    reference: float | None = None,
    colors: Mapping[str, str] | None = None,
) -> Figure:
    """``FRONTIER_PANELS``, one line per row (its points in weight order; ``colors`` by row name, else the
    colour cycle), the point at ``default_weight`` starred and ``reference`` (the compared progress) dashed."""
    fig, axes = _figure(len(FRONTIER_PANELS))
    for ax, (title, key, scale) in zip(axes, FRONTIER_PANELS, strict=True):
        for name, points in frontiers.items():
            rows = [(p[PROGRESS_KEY], p[key] * scale, p[WEIGHT_KEY]) for p in points if PROGRESS_KEY in p and key in p]
            if not rows:
                continue
            x, y, w = map(np.array, zip(*rows, strict=True))
            (line,) = ax.plot(x, y, "-o", ms=3, label=name, color=(colors or {}).get(name))
            at = np.isclose(w, default_weight)
            ax.plot(x[at], y[at], "*", ms=11, color=line.get_color())
        if reference is not None:
            ax.axvline(reference, color="0.4", ls="--", lw=1)
        ax.set_xlabel("progress at 5 s (m)")
        ax.set_title(title, fontsize=9)
        ax.set_box_aspect(1)
    axes[0].legend(fontsize=6, loc="best")
    fig.suptitle(f"progress frontier: progress weight swept, * = the planner's {default_weight:g}", fontsize=10)
    return fig


def plot_progress_frontier(
    frontiers: Mapping[str, Sequence[FrontierPoint]],
    path: str | Path,
    default_weight: float,
    reference: float | None = None,
    colors: Mapping[str, str] | None = None,
) -> Path:
    """``frontier_figure`` to ``path``."""
    return _save(frontier_figure(frontiers, default_weight, reference, colors), path)


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path
