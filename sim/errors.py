"""The base of every exception sim/ defines (a leaf: it imports nothing of the project).

Each sim exception also keeps the builtin base its callers catch (e.g. ``LaunchError`` is still
a ``ValueError``), so ``except SimError`` catches any of them and no existing ``except`` clause
changes meaning. tests/test_errors.py checks that every exception class in sim/ derives from it.
"""

from __future__ import annotations


class SimError(Exception):
    """Base of the exceptions sim/ raises on purpose."""
