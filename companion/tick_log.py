"""The tick log's formats (``ticks.jsonl``) and its one reader.

Version 1 (until r19): one JSON object per vehicle per tick, the record of
``companion.fleet.fleet_guidance.tick_record`` plus the service's fields.

Version 2 (the default): one JSON line per tick with every vehicle's record as columns::

    {"v": 2, "t_s": 16.7, "wall_s": 1767225616.7, "vehicles": ["uav1", "uav2"],
     "same": {"t_s": 16.7, "flags.emergency": false, ...},
     "cols": {"state.x_m": [969.9106, null], "mode": [[6, 0], [6, 0]], ...},
     "none": {"state": [1]}, "absent": {"group": [0]}}

A nested dict is flattened to dotted columns (``state.x_m``); a column whose value is the same
(equal, same type) for every vehicle is written once in ``same``; ``none`` lists the vehicles
whose dict was null (``state`` of a vehicle without fresh telemetry), ``absent`` those whose
record lacked the key (``group`` outside a group). Lists are values (``mode``). The top-level
``t_s`` and ``wall_s`` repeat ``same``'s for a reader of raw lines. Nothing is lost:
:func:`expand` gives back the v1 records exactly (``tests/test_tick_log.py``).

A log folder may hold both versions (a companion appends to ``ticks.jsonl`` across restarts,
also across an upgrade): :func:`read_ticks` reads either, line by line.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from companion.logs import JsonlError, read_jsonl

TICK_FORMAT = 2
"""The version this companion writes by default (``logging.tick_format``)."""
FORMATS = (1, 2)

class _Mark:
    """A place in a column that holds no value (see ABSENT, UNDER_NULL)."""


ABSENT: Any = _Mark()
"""In a column given to :func:`columns_line`: this vehicle's record lacks the key."""
UNDER_NULL: Any = _Mark()
"""In a column given to :func:`columns_line`: the dict above this key is null for this
vehicle (listed in ``none``), so the place holds nothing to read."""


def tick_line(records: list[dict[str, Any]]) -> dict[str, Any]:
    """One tick's v1 records (each with ``vehicle``) as one v2 line."""
    keys = dict.fromkeys(k for r in records for k in r)
    keys.pop("vehicle", None)
    return columns_line([r["vehicle"] for r in records],
                        {k: [r.get(k, ABSENT) for r in records] for k in keys})


def columns_line(vehicles: list[str], columns: dict[str, list[Any]],
                 none: dict[str, list[int]] | None = None,
                 shared: dict[str, Any] | None = None) -> dict[str, Any]:
    """One tick as a v2 line from its columns: {path: a value per vehicle}, a path a top-level
    key or already dotted (``state.x_m``), a value ABSENT or UNDER_NULL or any JSON value, a
    dict value flattened here; ``none``: the dotted dicts already null per vehicle;
    ``shared``: {path: the one value every vehicle has} (the tick's time, the wind)."""
    same: dict[str, Any] = {}
    cols: dict[str, list[Any]] = {}
    nulls: dict[str, list[int]] = dict(none or {})
    absent: dict[str, list[int]] = {}
    for path, value in (shared or {}).items():
        # (a column of one: all of it goes to same, flattened, and never null or absent)
        _column(path, [value], same, cols, nulls, absent)
    for path, values in columns.items():
        _column(path, values, same, cols, nulls, absent)
    line: dict[str, Any] = {"v": 2}
    for key in ("t_s", "wall_s"):  # (for a reader of raw lines; expand uses same/cols)
        if key in same:
            line[key] = same[key]
    line["vehicles"] = vehicles
    line["same"] = same
    line["cols"] = cols
    if nulls:
        line["none"] = nulls
    if absent:
        line["absent"] = absent
    return line


def _column(path: str, values: list[Any], same: dict[str, Any], cols: dict[str, list[Any]],
            none: dict[str, list[int]], absent: dict[str, list[int]]) -> None:
    kinds = set(map(type, values))  # (one pass in C: the common column is of one kind)
    marked = _Mark in kinds
    gone = [i for i, v in enumerate(values) if v is ABSENT] if marked else []
    if gone:
        absent[path] = gone
    if dict in kinds and kinds <= {dict, type(None), _Mark}:
        dicts = [v for v in values if type(v) is dict]
        subkeys = dict.fromkeys(k for d in dicts for k in d)
        # (a key with a dot, or only empty dicts, would not round-trip: kept as a value)
        if subkeys and not any("." in k for k in subkeys):
            nulls = [i for i, v in enumerate(values) if v is None]
            if nulls:
                none[path] = nulls
            for k in subkeys:
                _column(f"{path}.{k}", [v.get(k, ABSENT) if type(v) is dict else UNDER_NULL
                                        for v in values], same, cols, none, absent)
            return
    # (under a null dict the value is never read: it does not keep a column from being same)
    known = [v for v in values if v is not UNDER_NULL] if marked else values
    if not gone and known and len(set(map(type, known)) if marked else kinds) == 1 \
            and known.count(known[0]) == len(known) and not _signed_zeros(known):
        same[path] = known[0]
    elif not known:
        same[path] = None
    else:
        cols[path] = [None if type(v) is _Mark else v for v in values] if marked else values


def _signed_zeros(values: list[Any]) -> bool:
    """Both 0.0 and -0.0 among equal values (== holds them one; the log keeps the sign)."""
    first = values[0]
    return (type(first) is float and first == 0.0
            and len({math.copysign(1.0, v) for v in values}) > 1)


def expand(line: dict[str, Any]) -> list[dict[str, Any]]:
    """A v2 line's per-vehicle records, in the v1 shape (key order aside)."""
    names: list[str] = line["vehicles"]
    same: dict[str, Any] = line.get("same", {})
    cols: dict[str, list[Any]] = line.get("cols", {})
    none = {p: set(ix) for p, ix in line.get("none", {}).items()}
    absent = {p: set(ix) for p, ix in line.get("absent", {}).items()}
    empty: set[int] = set()
    paths = []
    for path in [*same, *cols]:
        parts = path.split(".")
        prefixes = [".".join(parts[:j + 1]) for j in range(len(parts) - 1)]
        paths.append((path, parts, [(parts[j], absent.get(p, empty), none.get(p, empty))
                                    for j, p in enumerate(prefixes)],
                      absent.get(path, empty), same.get(path) if path in same else None,
                      cols.get(path)))
    out = []
    for i, name in enumerate(names):
        rec: dict[str, Any] = {"vehicle": name}
        for _path, parts, parents, gone, value, column in paths:
            d: dict[str, Any] = rec
            under_null = False
            for key, parent_gone, parent_none in parents:
                if i in parent_gone or i in parent_none:
                    if i in parent_none:
                        d[key] = None
                    under_null = True
                    break
                d = d.setdefault(key, {})
            if not under_null and i not in gone:
                d[parts[-1]] = value if column is None else column[i]
        out.append(rec)
    return out


def tick_records(line: dict[str, Any], where: str = "ticks") -> list[dict[str, Any]]:
    """The v1 records of one line of either version (a v1 line is one record)."""
    version = line.get("v")
    if version is None:
        return [line]
    if version == 2:
        return expand(line)
    raise JsonlError(f"{where}: tick log format {version!r} unknown (this companion reads "
                     f"{', '.join(map(str, FORMATS))})")


def read_ticks(path: Path, *, rotated: bool = True,
               skip_bad: bool = False) -> Iterator[dict[str, Any]]:
    """The one tick-log reader: every per-vehicle record of ``path`` (its rotation set with
    ``rotated``, as :func:`companion.logs.read_jsonl`), in the v1 shape, from lines of either
    version (mixed too), in the order written."""
    for line in read_jsonl(path, rotated=rotated, skip_bad=skip_bad):
        yield from tick_records(line, str(path))
