"""A sweep's figures: success rate and phase-settle time against each axis (a heat map for the
first two grid axes), and a scatter of the runs with the worst runs marked."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

WORST = 10
"""Runs marked on the scatter: the failing ones first, then the slowest to settle."""


def _axis_columns(rows: list[dict[str, Any]]) -> list[str]:
    if not rows:
        return []
    cols = [k for k in rows[0] if k.startswith("param:")]
    numeric = []
    for c in cols:
        vals = [r[c] for r in rows]
        if all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals):
            numeric.append(c)
    return numeric


def _settle(r: dict[str, Any], duration: float) -> float:
    v = r.get("phase_settle_s")
    return float(duration if v is None else v)


def write_figures(rows: list[dict[str, Any]], out: Path, duration_s: float) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    axes = _axis_columns(rows)
    ok = np.array([bool(r["success"]) for r in rows])
    settle = np.array([_settle(r, duration_s) for r in rows])
    for col in axes:
        x = np.array([float(r[col]) for r in rows])
        levels = np.unique(x)
        if levels.size > 12:  # a random axis: eight quantile bins
            edges = np.unique(np.quantile(x, np.linspace(0, 1, 9)))
            idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
            centres = 0.5 * (edges[:-1] + edges[1:])
        else:
            idx = np.searchsorted(levels, x)
            centres = levels
        rate = np.array([ok[idx == i].mean() if (idx == i).any() else np.nan
                         for i in range(len(centres))])
        med = np.array([np.median(settle[idx == i]) if (idx == i).any() else np.nan
                        for i in range(len(centres))])
        fig = Figure(figsize=(6, 4))
        FigureCanvasAgg(fig)
        ax1 = fig.subplots()
        ax1.plot(centres, 100 * rate, "o-", color="tab:green", label="success (paper verdict)")
        ax1.set_ylabel("success rate (%)")
        ax1.set_ylim(-5, 105)
        ax1.set_xlabel(col.removeprefix("param:"))
        ax2 = ax1.twinx()
        ax2.plot(centres, med, "s--", color="tab:blue", label="median phase settle")
        ax2.set_ylabel(f"phase settle time (s; {duration_s:g} = never)")
        fig.legend(loc="lower center", ncol=2, fontsize=8)
        fig.tight_layout(rect=(0, 0.06, 1, 1))
        name = "axis-" + col.removeprefix("param:").replace("[", "_").replace("]", "") + ".png"
        written.append(out / name)
        fig.savefig(written[-1], dpi=100)
    if len(axes) >= 2:
        cx, cy = axes[0], axes[1]
        xs = np.array([float(r[cx]) for r in rows])
        ys = np.array([float(r[cy]) for r in rows])
        ux, uy = np.unique(xs), np.unique(ys)
        if ux.size <= 40 and uy.size <= 40:
            fig = Figure(figsize=(11, 4.2))
            FigureCanvasAgg(fig)
            a1, a2 = fig.subplots(1, 2)
            for ax, values, title, cmap in ((a1, ok.astype(float) * 100, "success rate (%)",
                                             "RdYlGn"),
                                            (a2, settle, "median phase settle time (s)",
                                             "viridis_r")):
                grid = np.full((uy.size, ux.size), np.nan)
                for i, xv in enumerate(ux):
                    for j, yv in enumerate(uy):
                        sel = (xs == xv) & (ys == yv)
                        if sel.any():
                            grid[j, i] = (values[sel].mean() if title.startswith("success")
                                          else np.median(values[sel]))
                im = ax.imshow(grid, origin="lower", aspect="auto", cmap=cmap)
                ax.set_xticks(range(ux.size), [f"{v:g}" for v in ux], rotation=60,
                              fontsize=7)
                ax.set_yticks(range(uy.size), [f"{v:g}" for v in uy], fontsize=7)
                ax.set_xlabel(cx.removeprefix("param:"))
                ax.set_ylabel(cy.removeprefix("param:"))
                ax.set_title(title)
                fig.colorbar(im, ax=ax)
            fig.tight_layout()
            written.append(out / "grid.png")
            fig.savefig(written[-1], dpi=100)
    if axes:
        cx = axes[0]
        second = axes[1] if len(axes) > 1 else None
        xs = np.array([float(r[cx]) for r in rows])
        ys = (np.array([float(r[second]) for r in rows]) if second is not None
              else np.array([(r["min_clearance_m"] if r["min_clearance_m"] is not None
                              else np.nan) for r in rows], dtype=float))
        order = sorted(range(len(rows)), key=lambda i: (bool(ok[i]), -settle[i]))[:WORST]
        fig = Figure(figsize=(6.5, 4.5))
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        sc = ax.scatter(xs, ys, c=settle, cmap="viridis_r", s=14)
        ax.scatter(xs[~ok], ys[~ok], marker="x", color="red", s=24, label="fails")
        for i in order:
            ax.annotate(str(rows[i]["run"]), (xs[i], ys[i]), fontsize=7, color="darkred")
        ax.scatter(xs[order], ys[order], facecolors="none", edgecolors="darkred", s=80,
                   label=f"worst {len(order)} (run numbers)")
        ax.set_xlabel(cx.removeprefix("param:"))
        ax.set_ylabel(second.removeprefix("param:") if second else "min clearance (m)")
        fig.colorbar(sc, ax=ax, label="phase settle time (s)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        written.append(out / "worst.png")
        fig.savefig(written[-1], dpi=100)
    return written
