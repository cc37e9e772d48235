"""The fleet's planning error: a run that cannot start as planned (nothing was started)."""

from __future__ import annotations

from sim.errors import SimError


class LaunchError(SimError, ValueError):
    """The fleet cannot be started as planned (nothing was started)."""
