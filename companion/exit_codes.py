"""The process exit codes of every CLI of the project (companion/, sim/, scripts/), in one place.

A leaf: it imports nothing of the project. The values are the ones the CLIs always returned;
systemd's unit lists ``USAGE`` in RestartPreventExitStatus (a bad config is not retried).
"""

from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    """What a CLI's exit status means."""

    OK = 0
    """Done, and (for a run or a check) it passed."""
    FAILED = 1
    """A run or check that did not pass, or a process that failed."""
    USAGE = 2
    """Bad arguments, or a bad input file (config, log folder, recording)."""
    LINK = 3
    """A link could not be opened, bound or connected (or its peer is gone)."""
    UNREACHABLE = 4
    """The companion's vehicles never answered."""
    PREFLIGHT = 5
    """The companion refused to fly at preflight."""
    RUNNING = 6
    """Another companion already runs on the log folder."""
    INTERRUPTED = 130
    """Stopped by Ctrl-C / SIGINT before the end (128 + SIGINT, the shell's convention)."""
