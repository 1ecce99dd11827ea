"""Figures of the closed loop: an episode as a strip of frames, and each row's collision / progress point.

``plot_episode_strip``: one frame every ``every_s`` of an ``Episode`` (world frame, around the SDV): the lanes,
every actor's box then (grey; the SDV blue), the SDV's plan made then (blue), the forecast samples of that
replanning step (thin, coloured by time, when the driver kept them) and the paths every other actor actually
drove over the next ``FORECAST_S`` (black), and the SDV's own driven path (dashed blue).

``plot_closed_loop_frontier``: per row, at-fault collision % against progress (m), mean +- standard error
over episodes: the closed-loop counterpart of the open-loop progress frontier. A row driven under several
progress weights (``rl-prior drive --progress-weights``) is a curve, one point per weight, with its value at
the reference progress marked; a row without a sweep is one point (the planner's own weights).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from rl_prior.metrics.figure import panel_figure, save_figure
from rl_prior.planning.closed_loop import FORECAST_S, Episode
from rl_prior.planning.closed_loop_metrics import FrontierCurve, frontier_points
from rl_prior.planning.collision import box_corners

HALF_WIDTH_M = 45.0  # each frame's half extent around the SDV


def _box(ax: object, xy: np.ndarray, heading: float, size: np.ndarray, **style: object) -> None:
    c = box_corners(torch.tensor([*xy, heading, *size], dtype=torch.float64)).numpy()
    c = np.concatenate([c, c[:1]])
    ax.plot(c[:, 0], c[:, 1], **style)


def plot_episode_strip(episode: Episode, path: str | Path, every_s: float = 2.0, title: str = "") -> Path:
    """The strip of ``episode`` (module docstring) written to ``path``."""
    from matplotlib import colormaps
    from matplotlib.collections import LineCollection, PolyCollection

    dt, replan = 0.1, 0.5
    frames = list(range(0, len(episode.snapshots), round(every_s / dt)))
    fig, axes = panel_figure(len(frames))
    sdv_path = np.array([s.xy[s.index()[episode.sdv]] for s in episode.snapshots if episode.sdv in s.ids])
    lanes = [seg.polygon for seg in episode.net.graph.segments.values() if len(seg.polygon) >= 3]
    cmap = colormaps["rainbow"]
    for ax, k in zip(axes, frames, strict=True):
        snap = episode.snapshots[k]
        at = snap.index()
        centre = snap.xy[at[episode.sdv]] if episode.sdv in at else sdv_path[-1]
        ax.add_collection(PolyCollection(lanes, facecolors=(0.88, 0.88, 0.88), edgecolors="none"))
        ahead = episode.snapshots[k : k + round(FORECAST_S / dt) + 1]
        j = round(k * dt / replan)
        if j < len(episode.forecasts):
            ys = episode.forecasts[j][:10]  # [S, B, T, 2]: ten samples per actor
            seg = np.stack([ys[:, :, :-1], ys[:, :, 1:]], 3).reshape(-1, 2, 2)
            times = np.tile(np.arange(ys.shape[2] - 1), ys.shape[0] * ys.shape[1]) / (ys.shape[2] - 1)
            ax.add_collection(LineCollection(seg, colors=cmap(times), linewidths=0.5, alpha=0.5))
        for i, vid in enumerate(snap.ids):
            me = vid == episode.sdv
            _box(
                ax, snap.xy[i], snap.heading[i], snap.size[i], color="tab:blue" if me else "0.3", lw=1.2 if me else 0.7
            )
            if not me:
                path_i = np.array([s.xy[s.index()[vid]] for s in ahead if vid in s.ids])
                ax.plot(path_i[:, 0], path_i[:, 1], "-", color="black", lw=0.8)
        if j < len(episode.plans):
            ax.plot(episode.plans[j][:, 0], episode.plans[j][:, 1], "o-", color="tab:blue", ms=2, lw=1.2)
        ax.plot(sdv_path[:, 0], sdv_path[:, 1], "--", color="tab:blue", lw=0.8)
        ax.set_xlim(centre[0] - HALF_WIDTH_M, centre[0] + HALF_WIDTH_M)
        ax.set_ylim(centre[1] - HALF_WIDTH_M, centre[1] + HALF_WIDTH_M)
        ax.set_aspect("equal")
        ax.set_title(f"t = {k * dt:.1f} s", fontsize=9)
        ax.set_xlabel("x (m)")
    axes[0].set_ylabel("y (m)")
    mode = "reactive" if episode.reactive else "non-reactive"
    fig.suptitle(title or f"{episode.scenario_id}: {episode.driver} ({mode})", fontsize=10)
    return save_figure(fig, path)


def plot_closed_loop_frontier(
    summaries: Mapping[str, Mapping[str, float]],
    path: str | Path,
    frontiers: Mapping[str, FrontierCurve] | None = None,
    reference_progress: float | None = None,
) -> Path:
    """At-fault collision % against progress per row (``closed_loop_metrics.summarize``), with standard
    errors; a row with a frontier (``frontiers``: its episodes per progress weight) as its curve through
    one point per weight (the weights written beside), the reference progress (``reference_progress``) as a
    dashed line and each row's value there as a cross (module docstring)."""
    fig, (ax,) = panel_figure(1)
    frontiers = frontiers or {}
    for i, (name, s) in enumerate(summaries.items()):
        if "progress" not in s or "at_fault_collision" not in s:
            continue
        color = f"C{i % 10}"
        if name in frontiers:
            points = [p for p in frontier_points(frontiers[name]) if "progress" in p]
            x = [p["progress"] for p in points]
            y = [100.0 * p["at_fault_collision"] for p in points]
            xerr = [p.get("se/progress", np.nan) for p in points]
            yerr = [100.0 * p.get("se/at_fault_collision", np.nan) for p in points]
            ax.errorbar(x, y, xerr=xerr, yerr=yerr, fmt="o-", ms=3, lw=1, capsize=2, color=color, label=name)
            for p, xi, yi in zip(points, x, y, strict=True):
                ax.annotate(f"{p['progress_weight']:g}", (xi, yi), fontsize=5, xytext=(2, -6),
                            textcoords="offset points", color=color)  # fmt: skip
            if reference_progress is not None and "at_fault_collision_equal_progress" in s:
                ax.plot([reference_progress], [100.0 * s["at_fault_collision_equal_progress"]], "x", ms=7, color=color)
            continue
        xerr, yerr = s.get("se/progress", np.nan), 100.0 * s.get("se/at_fault_collision", np.nan)
        ax.errorbar(s["progress"], 100.0 * s["at_fault_collision"], xerr=xerr, yerr=yerr, fmt="o", capsize=3,
                    color=color, label=name)  # fmt: skip
    if reference_progress is not None:
        ax.axvline(reference_progress, color="0.5", ls="--", lw=0.8, label="equal progress")
    ax.legend(fontsize=5, loc="best")
    ax.set_xlabel("progress over the episode (m)")
    ax.set_ylabel("at-fault collision (% of episodes)")
    what = "a point per progress weight" if frontiers else "a point per row"
    ax.set_title(f"closed loop: at-fault collisions against progress\n({what}; mean +- s.e. over episodes)", fontsize=8)
    return save_figure(fig, path)
