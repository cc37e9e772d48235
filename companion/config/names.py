"""The vehicle-name rule, one definition for every file that names a vehicle: the companion's
config (``vehicles[i].name``) and the simulator's scenarios (which ``sim fleet`` turns into
companion configs). A leaf: it imports nothing of the project.

A vehicle name is a plain file name, since it becomes ``LOGDIR/<name>.tlog`` (and goes into
STATUSTEXT and the stubs' command lines): 1 to 32 characters, each a letter (A-Z, a-z), a
digit, ``_``, ``-`` or ``.``, not starting with ``.``. No ``/``, no spaces, no control
characters. Within one file the names are unique, and no name may be another's rotated log
(``uav.1`` beside ``uav``: ``uav.1.tlog`` is also uav's first rotated tlog).
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from typing import Annotated

from pydantic import AfterValidator

VEHICLE_NAME_MAX = 32
_NAME_RE = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]*")

VEHICLE_NAME_RULE = (f"a vehicle name is a plain file name (it becomes LOGDIR/<name>.tlog): "
                     f"1 to {VEHICLE_NAME_MAX} letters, digits, '_', '-' or '.', "
                     "not starting with '.'")
"""The rule in plain words, as every refusal states it."""


def vehicle_name_problem(name: str) -> str | None:
    """Why ``name`` breaks the rule (one line, the rule stated), or None when it is fine."""
    if _NAME_RE.fullmatch(name) and len(name) <= VEHICLE_NAME_MAX:
        return None
    if not name:
        why = "is empty"
    elif len(name) > VEHICLE_NAME_MAX:
        why = f"has {len(name)} characters"
    elif name.startswith("."):
        why = "starts with '.'"
    else:
        bad = next((c for c in name if not (c.isascii() and (c.isalnum() or c in "_-."))), "")
        why = f"holds {bad!r}" if bad else "is not allowed"
    return f"{name!r} {why}; {VEHICLE_NAME_RULE}"


def _checked(name: str) -> str:
    problem = vehicle_name_problem(name)
    if problem is not None:
        raise ValueError(problem)
    return name


VehicleName = Annotated[str, AfterValidator(_checked)]
"""A pydantic field type that holds to the rule (a non-string is refused as one)."""


def rotated_log_clashes(names: Iterable[str]) -> list[str]:
    """The names that are another name's rotated log (``uav.1`` beside ``uav``), sorted."""
    known = set(names)
    return sorted(n for n in known if "." in n and n.rsplit(".", 1)[1].isdigit()
                  and n.rsplit(".", 1)[0] in known)
