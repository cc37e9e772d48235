"""The run's figures (contract file names): the paper's Fig. 1-3 from a trajectory.

* ``fig_trajectories.png``: vehicle paths, target track, obstacles (t = 0, and the end
  position of moving ones), standoff circle about the final target position;
* ``fig_range.png``: range to the target per vehicle vs time, standoff line and tolerance band;
* ``fig_phase.png``: neighbour phase gaps vs time on the fleet grid, desired spacing +- band.

Rendering uses the Agg canvas on bare ``Figure`` objects (no pyplot, no display, no global
backend switch), so it is safe in tests, headless runs and threads.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from companion.analysis.clearance import obstacles_from_resolved
from companion.analysis.figure_files import FIGURE_FILES
from companion.analysis.fleet_grid import fleet_grid, phase_gaps, phase_spacing_deg
from companion.analysis.metrics import PHASE_TOLERANCE_DEG, RANGE_TOLERANCE_M
from companion.analysis.trajectory import Trajectory
from companion.guidance.geometry import polygon_centroid
from companion.guidance.obstacles import Obstacle

PLOT_POINTS = 2000
"""Samples per vehicle drawn at most: more adds time, not information, at figure size."""
_DPI = 120
_OBSTACLE_COLOUR = "0.45"


# Fixed margins (inches) about the one axes: room for the tick labels, axis labels and title.
# A layout engine ("constrained", tight_layout) measures every text of the figure again before
# it draws (a third of the drawing time); every figure here has the same furniture.
_MARGIN_IN = {"left": 0.8, "right": 0.15, "bottom": 0.55, "top": 0.35}
_PNG = {"compress_level": 1}
"""zlib level of the PNG files: level 6 (PIL's default) spends a fifth of the drawing time for
files about a third smaller."""


def _new_figure(width_in: float = 8.0, height_in: float = 5.0) -> tuple[Figure, Axes]:
    fig = Figure(figsize=(width_in, height_in), dpi=_DPI)
    FigureCanvasAgg(fig)
    m = _MARGIN_IN
    fig.subplots_adjust(left=m["left"] / width_in, right=1 - m["right"] / width_in,
                        bottom=m["bottom"] / height_in, top=1 - m["top"] / height_in)
    return fig, fig.add_subplot()


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, pil_kwargs=_PNG)
    return path


def _plot_period_s(traj: Trajectory) -> float | None:
    """Decimation period that leaves at most about PLOT_POINTS samples per vehicle."""
    if len(traj) == 0:
        return None
    span_s = float(traj.t_s.max() - traj.t_s.min())
    per_vehicle = len(traj) / max(len(traj.vehicles()), 1)
    return span_s / PLOT_POINTS if per_vehicle > PLOT_POINTS and span_s > 0 else None


def _target_track(traj: Trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, x, y) of the target over all rows that carry it, sorted by time."""
    has = np.isfinite(traj.target_x_m) & np.isfinite(traj.target_y_m)
    order = np.argsort(traj.t_s[has], kind="stable")
    return traj.t_s[has][order], traj.target_x_m[has][order], traj.target_y_m[has][order]


def _draw_obstacle(ax: Axes, ob: Obstacle, t_s: float, *, filled: bool,
                   label: str | None) -> None:
    v = ob.vertices(t_s)
    style: dict[str, Any] = ({"facecolor": _OBSTACLE_COLOUR, "edgecolor": "0.2", "alpha": 0.6}
                             if filled else
                             {"fill": False, "edgecolor": "0.3", "linestyle": "--"})
    if ob.kind == "circle":
        ax.add_patch(Circle((v[0].real, v[0].imag), ob.radius_m, label=label, **style))
    elif ob.kind == "polygon":
        ax.add_patch(Polygon(np.column_stack([v.real, v.imag]), closed=True, label=label,
                             **style))
    else:
        ax.plot(v.real, v.imag, color="0.2" if filled else "0.3",
                linewidth=4 if filled else 2, linestyle="-" if filled else "--",
                solid_capstyle="round", label=label)


def _reference_point(ob: Obstacle, t_s: float) -> complex:
    v = ob.vertices(t_s)
    if ob.kind == "polygon":
        return polygon_centroid(v)
    return complex(np.mean(v))


def _fig_trajectories(traj: Trajectory, resolved: Mapping[str, Any], path: Path) -> Path:
    fig, ax = _new_figure(8.0, 7.0)
    t_end = float(traj.t_s.max()) if len(traj) else 0.0
    for name in traj.vehicles():
        v = traj.for_vehicle(name)
        (line,) = ax.plot(v.x_m, v.y_m, linewidth=1.2, label=name)
        ax.plot(v.x_m[0], v.y_m[0], "o", color=line.get_color(), markersize=6)
        ax.plot(v.x_m[-1], v.y_m[-1], ">", color=line.get_color(), markersize=5)
    _, tx, ty = _target_track(traj)
    if tx.size:
        ax.plot(tx, ty, "k--", linewidth=1.2, label="target track")
        ax.plot(tx[0], ty[0], "ks", markersize=5)
        ring = Circle((tx[-1], ty[-1]), float(resolved["standoff_radius_m"]), fill=False,
                      linestyle=":", edgecolor="k", linewidth=1.2,
                      label="standoff circle (final target)")
        ax.add_patch(ring)
    labelled_static = labelled_moving = False
    for ob in obstacles_from_resolved(resolved):
        _draw_obstacle(ax, ob, 0.0, filled=True,
                       label=None if labelled_static else "obstacle at t = 0 s")
        labelled_static = True
        if ob.velocity != 0 and t_end > 0:
            _draw_obstacle(ax, ob, t_end, filled=False,
                           label=None if labelled_moving else f"moving obstacle at "
                                                              f"t = {t_end:.0f} s")
            labelled_moving = True
            a, b = _reference_point(ob, 0.0), _reference_point(ob, t_end)
            ax.annotate("", xy=(b.real, b.imag), xytext=(a.real, a.imag),
                        arrowprops={"arrowstyle": "->", "color": "0.2", "linewidth": 1.2})
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title("Trajectories (o start, > end), target track and obstacles")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return _save(fig, path)


def _fig_range(traj: Trajectory, resolved: Mapping[str, Any], path: Path) -> Path:
    fig, ax = _new_figure()
    standoff_m = float(resolved["standoff_radius_m"])
    ax.axhspan(standoff_m - RANGE_TOLERANCE_M, standoff_m + RANGE_TOLERANCE_M, color="g",
               alpha=0.15, label=f"standoff ± {RANGE_TOLERANCE_M:g} m")
    ax.axhline(standoff_m, color="g", linestyle="--", linewidth=1.0,
               label=f"standoff {standoff_m:g} m")
    for name in traj.vehicles():
        v = traj.for_vehicle(name)
        ax.plot(v.t_s, np.hypot(v.x_m - v.target_x_m, v.y_m - v.target_y_m), linewidth=1.2,
                label=name)
    ax.set_xlabel("mission time (s)")
    ax.set_ylabel("range to target (m)")
    ax.set_title("Range to target")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return _save(fig, path)


def _fig_phase(traj: Trajectory, resolved: Mapping[str, Any], path: Path,
               grid_period_s: float | None) -> Path:
    fig, ax = _new_figure()
    gaps = phase_gaps(fleet_grid(traj, grid_period_s), phase_spacing_deg(resolved))
    tol = PHASE_TOLERANCE_DEG
    if gaps.t_s.size and np.any(gaps.count >= 2):
        # Sorted desired gaps hold at most two distinct values (chain: spacing and the rest).
        with np.errstate(all="ignore"):
            lo = np.nanmin(np.where(gaps.count[:, None] >= 2, gaps.desired_deg, np.nan), axis=1)
            hi = np.nanmax(np.where(gaps.count[:, None] >= 2, gaps.desired_deg, np.nan), axis=1)
        spaced = np.isfinite(lo)
        ax.fill_between(gaps.t_s, lo - tol, lo + tol, where=spaced, color="g", alpha=0.15,
                        label=f"desired ± {tol:g}°")
        ax.fill_between(gaps.t_s, hi - tol, hi + tol, where=spaced & (hi > lo), color="g",
                        alpha=0.15)
        ax.plot(gaps.t_s, lo, "g--", linewidth=0.8)
        ax.plot(gaps.t_s, np.where(hi > lo, hi, np.nan), "g--", linewidth=0.8)
        for k in range(gaps.gaps_deg.shape[1]):
            column = gaps.gaps_deg[:, k]
            if np.any(np.isfinite(column)):
                ax.plot(gaps.t_s, column, linewidth=1.0, label=f"gap {k + 1} (ascending)")
    ax.set_ylim(0.0, 360.0)
    ax.set_yticks(np.arange(0, 361, 60))
    ax.set_xlabel("mission time (s)")
    ax.set_ylabel("neighbour phase gap (deg)")
    ax.set_title("Phase gaps between neighbours around the circle (sorted)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return _save(fig, path)


def warm_up() -> None:
    """Draw a small figure with the furniture of the real ones (title, labels, ticks, legend,
    a patch) into memory: the first draw of a process loads the font and fills matplotlib's
    caches (text layout, tick formatting), which the figure worker does while it waits for
    the run instead of after it."""
    fig, ax = _new_figure(2.0, 2.0)
    ax.plot([0.0, 1.0], [0.0, 1.0], label="x")
    ax.add_patch(Circle((0.5, 0.5), 0.2, fill=False, linestyle=":"))
    ax.fill_between([0.0, 1.0], [0.0, 0.1], [0.2, 0.3], alpha=0.15)
    ax.set_title("warm-up (°)")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    fig.canvas.draw()


def figure_jobs(traj: Trajectory, resolved: Mapping[str, Any],
                out_dir: str | Path) -> list[Callable[[], Path]]:
    """One callable per figure of ``FIGURE_FILES`` (in that order), each drawing and writing
    its file: ``write_figures`` runs them in turn, the figure worker on two processes."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    period_s = _plot_period_s(traj)
    small = traj.decimate(period_s) if period_s is not None else traj
    trajectories, range_, phase = (out / name for name in FIGURE_FILES)
    return [
        lambda: _fig_trajectories(small, resolved, trajectories),
        lambda: _fig_range(small, resolved, range_),
        lambda: _fig_phase(traj, resolved, phase, period_s),
    ]


def write_figures(traj: Trajectory, resolved: Mapping[str, Any],
                  out_dir: str | Path) -> list[Path]:
    """Write fig_trajectories.png, fig_range.png and fig_phase.png into ``out_dir``."""
    return [draw() for draw in figure_jobs(traj, resolved, out_dir)]
