"""The planning figures, PNG with matplotlib's Agg canvas, in the SDV frame (forward up, left to the left)
(a run's training curves: ``rl_prior.training.curves``):

- ``plot_scene_forecasts``: the paper's Fig. 5 view: the map (vehicle lanes grey, lanes under a red light
  pink) with every actor's forecast samples coloured by time, the ground truth in black, the SDV's box;
- ``plot_plan_comparison``: the paper's Fig. 6: two forecasters side by side on one scene, each with its
  samples, the chosen plan (thick blue), the SDV's logged path (dashed green) and a red cross where the plan
  collides with an actor's ground truth, labelled with its ``CollisionKind``;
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

from rl_prior.metrics.figure import panel_figure, save_figure
from rl_prior.planning.collision import box_corners
from rl_prior.planning.evaluate import SceneRecord
from rl_prior.planning.frontier import PROGRESS_KEY, WEIGHT_KEY, FrontierPoint
from rl_prior.planning.metrics import AT_FAULT, CollisionKind, collision_events

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.colors import Colormap, Normalize
    from matplotlib.figure import Figure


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

    fig, (ax,) = panel_figure(1)
    T = record.obstacles.boxes.shape[2]
    norm, cmap = Normalize(0.0, (T - 1) * record.scene.dt), colormaps["rainbow"]
    _draw_map(ax, record)
    _draw_samples(ax, record, norm, cmap)
    _draw_box(ax, record.plan.proposals.boxes(*record.scene.sdv_size)[0, 0], color="tab:blue", lw=1.5)
    _finish(ax, record, title or f"{record.scene.scenario_id} @ step {record.scene.time_index}")
    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, label="time into the future (s)", shrink=0.7)
    return save_figure(fig, path)


def plot_plan_comparison(records: Sequence[SceneRecord], names: Sequence[str], path: str | Path) -> Path:
    """Fig. 6: the same scene planned with each forecaster's samples, side by side (module docstring)."""
    from matplotlib import colormaps
    from matplotlib.colors import Normalize

    fig, axes = panel_figure(len(records))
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
    return save_figure(fig, path)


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
    fig, axes = panel_figure(len(FRONTIER_PANELS))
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
    return save_figure(frontier_figure(frontiers, default_weight, reference, colors), path)
