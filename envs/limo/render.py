"""Draw the Limo map, the goals and one rollout to a PNG.

A pure function of arrays: it builds its own matplotlib Figure on the Agg canvas, so it needs no
display and leaves pyplot's global state alone (safe in tests and worker processes).
"""

import os
from typing import Optional

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from envs.limo import map_data
from envs.limo.arena import Arena

LINE_YELLOW = "#e0b000"
VIEW_MARGIN = 0.1  # m beyond the boundary's bounds


def _frame(ax, arena: Arena) -> None:
    """The view: the arena's bounds and a margin (the paper's map: its 3 x 3 m frame)."""
    (x0, y0), (x1, y1) = arena.bounds
    ax.set_xlim(x0 - VIEW_MARGIN, x1 + VIEW_MARGIN)
    ax.set_ylim(y0 - VIEW_MARGIN, y1 + VIEW_MARGIN)


def render_rollout(
    out_path,
    trajectory,
    goal,
    *,
    lidar_origin=None,
    lidar_points=None,
    goals=map_data.GOALS,
    goal_radius: float = 0.2,
    arena: Arena = map_data.PAPER,
    title: Optional[str] = None,
    size_px: int = 800,
    dpi: int = 100,
) -> str:
    """Write a PNG of size_px x size_px pixels and return its path.

    trajectory (T, 2) positions in meters, start first; goal (2,) the episode's goal; lidar_origin (2,)
    and lidar_points (R, 2) optional rays to draw (world-frame hit points, as in the observation
    times 1.5); goals (G, 2) all candidate goals.
    """
    trajectory = np.asarray(trajectory, np.float64).reshape(-1, 2)
    goal = np.asarray(goal, np.float64).reshape(2)
    figure = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
    FigureCanvasAgg(figure)
    ax = figure.add_axes((0.06, 0.06, 0.9, 0.88))

    outer = np.asarray(arena.boundary)
    ax.add_patch(Polygon(outer, closed=True, facecolor="#f4f4f4", edgecolor="black", linewidth=2))
    for region in arena.region_polygons:
        ax.add_patch(
            Polygon(np.asarray(region), closed=True, facecolor="#fff3c4", edgecolor=LINE_YELLOW, linewidth=2.5)
        )

    for g in np.asarray(goals, np.float64).reshape(-1, 2):
        ax.add_patch(Circle(g, goal_radius, facecolor="none", edgecolor="#9a9a9a", linestyle=":", linewidth=1))
        ax.plot(*g, marker="o", color="#9a9a9a", markersize=4)
    ax.add_patch(Circle(goal, goal_radius, facecolor="#d6f5d6", edgecolor="green", linewidth=1.5, alpha=0.8))
    ax.plot(*goal, marker="*", color="green", markersize=16, label="goal")

    if lidar_origin is not None and lidar_points is not None:
        origin = np.asarray(lidar_origin, np.float64).reshape(2)
        for point in np.asarray(lidar_points, np.float64).reshape(-1, 2):
            ax.plot([origin[0], point[0]], [origin[1], point[1]], color="#d04040", linewidth=0.6, alpha=0.6)
            ax.plot(*point, marker=".", color="#d04040", markersize=3)

    if len(trajectory):
        ax.plot(trajectory[:, 0], trajectory[:, 1], color="#1f5fbf", linewidth=1.5, label="trajectory")
        ax.scatter(trajectory[:, 0], trajectory[:, 1], c=np.arange(len(trajectory)), cmap="viridis", s=8, zorder=3)
        ax.plot(*trajectory[0], marker="s", color="black", markersize=7, label="start")
        ax.plot(*trajectory[-1], marker="X", color="#1f5fbf", markersize=9, label="end")

    _frame(ax, arena)
    ax.set_aspect("equal")
    ax.grid(True, linewidth=0.3, alpha=0.5)
    ax.legend(loc="upper center", ncol=4, fontsize=8, frameon=False, bbox_to_anchor=(0.5, 1.06))
    if title:
        figure.suptitle(title, fontsize=10, y=0.995)

    out_path = os.fspath(out_path)
    os.makedirs(os.path.dirname(out_path) or ".", exist_ok=True)
    figure.savefig(out_path, dpi=dpi, format="png")  # no bbox_inches="tight": the size stays size_px
    return out_path


def render_paths(
    out_path,
    paths,
    d_min: float,
    d_max: float,
    title: str,
    goals=map_data.GOALS,
    goal_radius: float = 0.2,
    dpi: int = 100,
    arena: Arena = map_data.PAPER,
) -> str:
    """The map with several drives, each step coloured by its duration (long actions in the open,
    short ones near lines); a goal drawn o when its drive was clean, x when not. paths: dicts of
    xy (T+1, 2), durations (T,), goal (2,) and clean (bool), and optionally arcs (T, K, 2), each
    step's driven arc (drawn instead of the chord)."""
    from matplotlib import cm, colors
    from matplotlib.collections import LineCollection

    fig = Figure(figsize=(7.5, 6.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.add_patch(Polygon(np.asarray(arena.boundary), closed=True, fill=False, edgecolor="black", lw=2))
    for region in arena.region_polygons:
        ax.add_patch(Polygon(np.asarray(region), closed=True, facecolor="#fff3c4", edgecolor=LINE_YELLOW, lw=2))
    for g in np.asarray(goals):
        ax.add_patch(Circle(g, goal_radius, fill=False, edgecolor="tab:gray", lw=0.8, ls="--"))
    norm = colors.Normalize(d_min, d_max)
    for p in paths:
        xy = np.asarray(p["xy"], np.float64)
        if "arcs" in p:  # each step along the arc it drives, in pieces of one colour
            arcs = np.asarray(p["arcs"], np.float64)
            pieces = np.stack([arcs[:, :-1], arcs[:, 1:]], 2).reshape(-1, 2, 2)
            colour = np.repeat(np.asarray(p["durations"]), arcs.shape[1] - 1)
        else:
            pieces, colour = np.stack([xy[:-1], xy[1:]], 1), np.asarray(p["durations"])
        lc = LineCollection(pieces, cmap="viridis", norm=norm, linewidths=2.2)
        lc.set_array(colour)
        ax.add_collection(lc)
        ax.plot(*xy[1:].T, ".", color="black", ms=3)
        ax.plot(*p["goal"], "o" if p["clean"] else "x", color="tab:red", ms=9, mfc="none", mew=2)
    fig.colorbar(cm.ScalarMappable(norm=norm, cmap="viridis"), ax=ax, label="duration of the action (s)")
    _frame(ax, arena)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=10)
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    fig.savefig(out_path, dpi=dpi)
    return str(out_path)
