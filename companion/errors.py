"""The base of every exception companion/ defines (a leaf: it imports nothing of the project).

Each project exception also keeps the builtin base its callers catch (e.g. ``ConfigError`` is
still a ``ValueError``), so ``except CompanionError`` catches any of them and no existing
``except`` clause changes meaning. tests/test_errors.py checks that every exception class in
companion/ derives from it.
"""

from __future__ import annotations


class CompanionError(Exception):
    """Base of the exceptions companion/ raises on purpose."""
