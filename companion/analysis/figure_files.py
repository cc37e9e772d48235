"""The file names of a run's figures: a leaf module, so that the files can be named (outputs,
the figure worker) without importing matplotlib (plots)."""

from __future__ import annotations

FIGURE_FILES = ("fig_trajectories.png", "fig_range.png", "fig_phase.png")
"""The figures a run writes (``plots.write_figures``), in its order."""
