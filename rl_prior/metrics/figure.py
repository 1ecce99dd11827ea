"""One actor's forecast drawn as in the paper's Fig. 4: reachable lanes, ground truth, samples coloured by time,
and the lanes a red light forbids at the prediction time (so a reader sees why a forecast stops).

Bird's-eye view in the actor frame, forward (+x) up and left (+y) to the left, so the picture reads like a map
seen from above with the actor driving up the page. Rendered with matplotlib's Agg canvas (no display, no
pyplot state).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import Tensor

from rl_prior import keys
from rl_prior.actions import Action
from rl_prior.constants import WAYPOINT_DT
from rl_prior.grid import RasterGrid

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

AV2_CREDIT = "Data: Argoverse 2, (c) 2022 Argo AI, LLC, CC BY-NC-SA 4.0"
"""Footer for figures made from the Argoverse 2 samples (their licence asks for attribution)."""
WOMD_CREDIT = "Data: Waymo Open Dataset, Waymo Dataset License Agreement for Non-Commercial Use"
"""Footer for figures made from the Waymo Open Motion Dataset (its licence covers anything derived from it)."""


def data_credit(source: str) -> str | None:
    """The footer a figure or table made from ``source`` (``DataConfig.source``) carries, else None."""
    if source.startswith("av2"):
        return AV2_CREDIT
    return WOMD_CREDIT if source == "womd" else None


_REACHABLE_RGB = (0.82, 0.82, 0.82)
_ROUTE_RGBA = (0.25, 0.45, 0.95, 0.35)
_RED_LIGHT_RGBA = (0.9, 0.1, 0.1, 0.45)


def _numpy(x: Tensor | np.ndarray) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, Tensor) else np.asarray(x)


def plot_actor_forecast(
    reachable_mask: Tensor | np.ndarray,
    future: Tensor | np.ndarray,
    future_valid: Tensor | np.ndarray,
    samples: Tensor | np.ndarray,
    grid: RasterGrid,
    path: str | Path,
    route_mask: Tensor | np.ndarray | None = None,
    waypoint_dt: float = WAYPOINT_DT,
    title: str | None = None,
    credit: str | None = None,
    zoom: bool = True,
    red_mask: Tensor | np.ndarray | None = None,
) -> Path:
    """Draw one actor and save it as a PNG.

    Args:
        reachable_mask: ``[X, Y]`` bool reachable lanes (grey).
        future: ``[T, 2]`` ground truth (black; only the valid waypoints are drawn).
        future_valid: ``[T]`` bool.
        samples: ``[S, T, 2]`` forecast samples (e.g. 50 smooth samples), each a line and its waypoints
            coloured by time with the rainbow map (violet at 0 s, red at the horizon).
        grid: the masks' raster grid.
        path: output PNG.
        route_mask: optional ``[X, Y]`` bool SDV route (translucent blue).
        waypoint_dt: seconds between waypoints (colour bar).
        title, credit: optional figure title and footer (pass ``AV2_CREDIT`` for Argoverse 2 data).
        zoom: crop to the drawn trajectories (with a margin) instead of the whole raster extent.
        red_mask: optional ``[X, Y]`` bool lanes a red light forbids entering at the prediction time
            (translucent red; the input raster's ``red_lanes`` channel).

    Returns:
        ``path`` as a ``Path``.
    """
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.cm import ScalarMappable
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    reach, truth, valid, ys = (_numpy(a) for a in (reachable_mask, future, future_valid, samples))
    if reach.shape != grid.shape or ys.ndim != 3 or ys.shape[-1] != 2 or truth.shape != ys.shape[1:]:
        raise ValueError(
            f"plot_actor_forecast: expected mask {list(grid.shape)}, future [T, 2], samples [S, T, 2]; got "
            f"{list(reach.shape)}, {list(truth.shape)}, {list(ys.shape)}"
        )
    if valid.shape != truth.shape[:1]:
        raise ValueError(f"plot_actor_forecast: future_valid must be [T={truth.shape[0]}], got {list(valid.shape)}")
    T = truth.shape[0]
    extent = (grid.y_min, grid.y_max, grid.x_min, grid.x_max)  # imshow: columns <-> y, rows <-> x

    fig = Figure(figsize=(6.4, 6.4), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    image = np.ones((*reach.shape, 3))
    image[reach.astype(bool)] = _REACHABLE_RGB
    ax.imshow(image, origin="lower", extent=extent, interpolation="nearest")
    if route_mask is not None:
        route = _numpy(route_mask).astype(bool)
        overlay = np.zeros((*route.shape, 4))
        overlay[route] = _ROUTE_RGBA
        ax.imshow(overlay, origin="lower", extent=extent, interpolation="nearest")
    if red_mask is not None:
        red = _numpy(red_mask).astype(bool)
        overlay = np.zeros((*red.shape, 4))
        overlay[red] = _RED_LIGHT_RGBA
        ax.imshow(overlay, origin="lower", extent=extent, interpolation="nearest")

    cmap = colormaps["rainbow"]
    norm = Normalize(0.0, (T - 1) * waypoint_dt)
    times = np.arange(T) * waypoint_dt
    # plot coordinates are (y, x): y horizontal (inverted below so +y is left), x vertical
    segments = np.stack([ys[:, :-1, ::-1], ys[:, 1:, ::-1]], axis=2).reshape(-1, 2, 2)
    segment_times = np.tile(0.5 * (times[:-1] + times[1:]), ys.shape[0])
    ax.add_collection(LineCollection(segments, colors=cmap(norm(segment_times)), linewidths=0.8, alpha=0.6))
    ax.scatter(ys[..., 1].ravel(), ys[..., 0].ravel(), c=np.tile(times, ys.shape[0]), cmap=cmap, norm=norm, s=5)

    logged = truth[valid.astype(bool)]
    ax.plot(logged[:, 1], logged[:, 0], "-o", color="black", ms=3, lw=1.5, label="ground truth")
    ax.plot([0.0], [0.0], marker="^", color="black", ms=9, ls="none", label="actor (heading up)")

    if zoom:
        points = np.concatenate([ys.reshape(-1, 2), logged, np.zeros((1, 2))])
        lo, hi = points.min(0) - 5.0, points.max(0) + 5.0
        centre, half = 0.5 * (lo + hi), max(0.5 * float((hi - lo).max()), 10.0)
        ax.set_xlim(min(centre[1] + half, grid.y_max), max(centre[1] - half, grid.y_min))
        ax.set_ylim(max(centre[0] - half, grid.x_min), min(centre[0] + half, grid.x_max))
    else:
        ax.set_xlim(grid.y_max, grid.y_min)
        ax.set_ylim(grid.x_min, grid.x_max)
    ax.set_aspect("equal")
    ax.set_xlabel("y (m, actor frame, left positive)")
    ax.set_ylabel("x (m, actor frame, forward)")
    handles = [Patch(color=_REACHABLE_RGB, label="reachable lanes")]
    if route_mask is not None:
        handles.append(Patch(color=_ROUTE_RGBA, label="SDV route"))
    if red_mask is not None and _numpy(red_mask).any():
        handles.append(Patch(color=_RED_LIGHT_RGBA, label="red light: lanes closed"))
    handles += ax.get_legend_handles_labels()[0]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2, fontsize=8, frameon=False)
    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, label="time into the future (s)", shrink=0.8)
    if title:
        ax.set_title(title, fontsize=10)
    if credit:
        fig.supxlabel(credit, fontsize=6, color="0.4", x=0.01, ha="left")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path


def plot_batch_actor(
    batch: TensorDictBase,
    samples: Tensor,
    index: int,
    grid: RasterGrid,
    path: str | Path,
    waypoint_dt: float = WAYPOINT_DT,
    credit: str | None = None,
) -> Path:
    """``plot_actor_forecast`` for actor ``index`` of a per-actor batch ``[B]`` and its samples ``[S, B, T, 2]``;
    draws the route when the batch has one, the lanes closed by a red light when it has the input raster, and
    titles the figure with the action label and the actor's ids."""
    label = int(batch.get(keys.ACTION_LABEL)[index])
    parts = [f"action {Action(label).label}"]
    for key in (keys.SCENARIO_INDEX, keys.TRACK_INDEX, keys.TIME_INDEX):
        if key in batch.keys(include_nested=True):
            parts.append(f"{key[-1]} {int(batch.get(key)[index])}")
    present = batch.keys(include_nested=True)
    route = batch.get(keys.ROUTE_MASK)[index] if keys.ROUTE_MASK in present else None
    red = None
    if keys.RASTER in present:
        from rl_prior.maps.raster import INPUT_CHANNELS  # deferred: the maps are not needed to draw otherwise

        red = batch.get(keys.RASTER)[index, INPUT_CHANNELS.index("red_lanes")].float() > 0.5
    return plot_actor_forecast(
        batch.get(keys.REACHABLE_MASK)[index],
        batch.get(keys.FUTURE)[index],
        batch.get(keys.FUTURE_VALID)[index],
        torch.as_tensor(samples)[:, index],
        grid,
        path,
        route_mask=route,
        waypoint_dt=waypoint_dt,
        title=", ".join(parts),
        credit=credit,
        red_mask=red,
    )


def panel_figure(ncols: int) -> tuple[Figure, list[Axes]]:
    """A figure of ``ncols`` panels side by side on matplotlib's Agg canvas (no display, no pyplot state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.6 * ncols, 6.4), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, [fig.add_subplot(1, ncols, i + 1) for i in range(ncols)]


def save_figure(fig: Figure, path: str | Path) -> Path:
    """``fig`` as PNG at ``path`` (its folder made); the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path
