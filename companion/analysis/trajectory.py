"""A run's trajectory: the columns of the ``trajectory.csv`` contract, with CSV I/O.

Contract (docs/architecture.md, "Files a run writes"): one row per vehicle per sample, columns
``t_s,vehicle,x_m,y_m,h_m,psi_rad,airspeed_m_s,turn_rate_rad_s,target_x_m,target_y_m`` in the
fleet-frame ENU plane and mission time. The target columns may be empty (NaN here). Rows of
different vehicles may have different sample times: every stub samples on its own clock.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields
from functools import cached_property
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.guidance.arrays import BoolArray, FloatArray, StrArray

COLUMNS: tuple[str, ...] = (
    "t_s", "vehicle", "x_m", "y_m", "h_m", "psi_rad", "airspeed_m_s", "turn_rate_rad_s",
    "target_x_m", "target_y_m",
)
HEADER = ",".join(COLUMNS)

# printf formats per numeric column: millimetres / milliseconds, micro-radians for angles.
_FORMATS: dict[str, str] = {
    "t_s": "%.3f",
    "x_m": "%.4f",
    "y_m": "%.4f",
    "h_m": "%.4f",
    "psi_rad": "%.6f",
    "airspeed_m_s": "%.4f",
    "turn_rate_rad_s": "%.6f",
    "target_x_m": "%.4f",
    "target_y_m": "%.4f",
}
_OPTIONAL = ("target_x_m", "target_y_m")
"""Columns that may be empty (NaN)."""


def _float_column(values: ArrayLike, n: int | None, name: str) -> FloatArray:
    arr = np.array(values, dtype=np.float64).reshape(-1)
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"column {name} has {arr.shape[0]} values, expected {n}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Columns of trajectory.csv as read-only numpy arrays of equal length (one per row).

    ``target_x_m`` / ``target_y_m`` hold NaN where the CSV field is empty.
    """

    t_s: FloatArray
    vehicle: StrArray
    x_m: FloatArray
    y_m: FloatArray
    h_m: FloatArray
    psi_rad: FloatArray
    airspeed_m_s: FloatArray
    turn_rate_rad_s: FloatArray
    target_x_m: FloatArray
    target_y_m: FloatArray

    @classmethod
    def from_columns(cls, t_s: ArrayLike, vehicle: ArrayLike | Sequence[str], x_m: ArrayLike,
                     y_m: ArrayLike, h_m: ArrayLike, psi_rad: ArrayLike,
                     airspeed_m_s: ArrayLike, turn_rate_rad_s: ArrayLike,
                     target_x_m: ArrayLike | None = None,
                     target_y_m: ArrayLike | None = None) -> Trajectory:
        """Build from column sequences; a missing target column is all NaN (empty)."""
        t = _float_column(t_s, None, "t_s")
        n = t.shape[0]
        names = np.array(vehicle, dtype=np.str_).reshape(-1)
        if names.shape[0] != n:
            raise ValueError(f"column vehicle has {names.shape[0]} values, expected {n}")
        names.setflags(write=False)
        nan = np.full(n, np.nan)
        return cls(
            t_s=t,
            vehicle=names,
            x_m=_float_column(x_m, n, "x_m"),
            y_m=_float_column(y_m, n, "y_m"),
            h_m=_float_column(h_m, n, "h_m"),
            psi_rad=_float_column(psi_rad, n, "psi_rad"),
            airspeed_m_s=_float_column(airspeed_m_s, n, "airspeed_m_s"),
            turn_rate_rad_s=_float_column(turn_rate_rad_s, n, "turn_rate_rad_s"),
            target_x_m=_float_column(nan if target_x_m is None else target_x_m, n,
                                     "target_x_m"),
            target_y_m=_float_column(nan if target_y_m is None else target_y_m, n,
                                     "target_y_m"),
        )

    @classmethod
    def empty(cls) -> Trajectory:
        return cls.from_columns(*([[]] * 8))

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def column(self, name: str) -> NDArray[np.float64] | StrArray:
        """A column by its contract name."""
        if name not in COLUMNS:
            raise KeyError(name)
        out: NDArray[np.float64] | StrArray = getattr(self, name)
        return out

    def take(self, index: NDArray[np.intp] | BoolArray | slice) -> Trajectory:
        """The rows selected by an index array or boolean mask, in that order."""
        return Trajectory(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    # -- vehicles ---------------------------------------------------------------------------

    # The per-vehicle views below are cached on the instance (its columns are read-only):
    # the metrics, the sweep's measures and the figures each split the same trajectory.

    @cached_property
    def _interleaved(self) -> int | None:
        """n when the rows are n vehicles interleaved in time order (row k of vehicle i at
        k n + i, each vehicle's times non-decreasing): the simulator's layout, whose
        per-vehicle rows are strided slices (no sort). None otherwise."""
        total = len(self)
        if total == 0:
            return None
        first = self.vehicle[0]
        again = np.flatnonzero(self.vehicle[1:] == first)
        n = int(again[0]) + 1 if again.size else total
        if total % n or len(set(self.vehicle[:n].tolist())) != n:
            return None
        if not np.array_equal(self.vehicle.reshape(-1, n), np.broadcast_to(
                self.vehicle[:n], (total // n, n))):
            return None
        if n < total and not np.all(np.diff(self.t_s.reshape(-1, n), axis=0) >= 0):
            return None
        return n

    @cached_property
    def _codes(self) -> tuple[tuple[str, ...], NDArray[np.intp]]:
        n = self._interleaved
        if n is not None:
            names = tuple(str(v) for v in self.vehicle[:n].tolist())
            return names, np.tile(np.arange(n, dtype=np.intp), len(self) // n)
        uniq, first, inverse = np.unique(self.vehicle, return_index=True, return_inverse=True)
        order = np.argsort(first)
        rank = np.empty_like(order)
        rank[order] = np.arange(order.shape[0])
        return (tuple(str(uniq[i]) for i in order),
                rank[inverse.reshape(-1)].astype(np.intp))

    @cached_property
    def _rows(self) -> tuple[slice | NDArray[np.intp], ...]:
        n = self._interleaved
        if n is not None:
            return tuple(slice(i, None, n) for i in range(n))
        names, code = self._codes
        # One stable sort by (vehicle, time) for all vehicles: within a vehicle the order of
        # a stable sort by time of its rows (ties in row order).
        order = np.lexsort((self.t_s, code))
        bounds = np.searchsorted(code[order], np.arange(len(names) + 1))
        return tuple(order[bounds[i]:bounds[i + 1]] for i in range(len(names)))

    def vehicles(self) -> list[str]:
        """Vehicle names in order of first appearance."""
        return list(self._codes[0])

    def vehicle_codes(self) -> tuple[list[str], NDArray[np.intp]]:
        """(names in first-seen order, per-row index into those names)."""
        names, code = self._codes
        return list(names), code.copy()

    def vehicle_rows(self, index: int) -> slice | NDArray[np.intp]:
        """The rows of vehicle ``index`` (of ``vehicles()``), sorted by time (stable for
        equal times): a slice or an index array."""
        return self._rows[index]

    def for_vehicle(self, name: str) -> Trajectory:
        """The rows of one vehicle, sorted by time (stable for equal times)."""
        names = self._codes[0]
        if name not in names:
            return self.take(np.zeros(0, dtype=np.intp))
        return self.take(self._rows[names.index(name)])

    @staticmethod
    def concat(parts: Iterable[Trajectory]) -> Trajectory:
        """Merge trajectories (e.g. one per stub), sorted by t_s, then by vehicle first-seen
        order across ``parts``."""
        parts = list(parts)
        if not parts:
            return Trajectory.empty()
        merged = Trajectory(**{f.name: np.concatenate([getattr(p, f.name) for p in parts])
                               for f in fields(Trajectory)})
        _, code = merged.vehicle_codes()
        return merged.take(np.lexsort((code, merged.t_s)))

    def decimate(self, period_s: float) -> Trajectory:
        """Per vehicle, the first sample in each time bin [k period, (k+1) period).

        Bins are aligned to t = 0 for every vehicle, so decimated vehicles stay in step even
        when their stubs sample at different times. Row order is kept.
        """
        if not period_s > 0:
            raise ValueError(f"decimate period must be > 0, got {period_s}")
        if len(self) == 0:
            return self
        _, code = self.vehicle_codes()
        # 1e-9 so that a sample at 2.9999999999 s (float drift) counts as the 3 s sample.
        bins = np.floor(self.t_s / period_s + 1e-9).astype(np.int64)
        order = np.lexsort((self.t_s, code))
        c, b = code[order], bins[order]
        first = np.ones(order.shape[0], dtype=bool)
        first[1:] = (c[1:] != c[:-1]) | (b[1:] != b[:-1])
        keep = np.zeros(len(self), dtype=bool)
        keep[order[first]] = True
        return self.take(np.flatnonzero(keep))

    # -- CSV --------------------------------------------------------------------------------

    def write_csv(self, path: str | Path) -> Path:
        """Write the contract's CSV (header + one line per row; NaN targets as empty fields).

        Raises ValueError for data the reader would reject (non-finite required values,
        vehicle names that are empty or hold a comma or line break).
        """
        path = Path(path)
        for name in COLUMNS:
            if name in _OPTIONAL or name == "vehicle":
                continue
            bad = ~np.isfinite(getattr(self, name))
            if np.any(bad):
                raise ValueError(f"{path}: line {int(np.flatnonzero(bad)[0]) + 2}: {name} is "
                                 "not finite")
        for vehicle in self.vehicles():
            if not vehicle.strip() or any(c in vehicle for c in ",\r\n"):
                raise ValueError(f"{path}: vehicle name {vehicle!r} cannot be written to CSV")
        # Optional columns pre-formatted (NaN -> ""), the rest by one printf per row.
        optional = [[_FORMATS[name] % v if not math.isnan(v) else ""
                     for v in getattr(self, name).tolist()] for name in _OPTIONAL]
        row_format = ",".join("%s" if name in _OPTIONAL or name == "vehicle"
                              else _FORMATS[name] for name in COLUMNS)
        required = [getattr(self, name).tolist() for name in COLUMNS if name not in _OPTIONAL]
        body = "\n".join([row_format % row for row in zip(*required, *optional, strict=True)])
        path.write_text(HEADER + "\n" + (body + "\n" if body else ""), encoding="utf-8")
        return path

    @classmethod
    def read_csv(cls, path: str | Path) -> Trajectory:
        """Read a contract CSV. Bad data raises ValueError naming the file, line and column."""
        path = Path(path)
        lines = path.read_text(encoding="utf-8").splitlines()
        while lines and not lines[-1].strip():
            lines.pop()
        if not lines:
            raise ValueError(f"{path}: line 1: empty file, expected header {HEADER!r}")
        header = [h.strip() for h in lines[0].lstrip("\ufeff").split(",")]
        if header != list(COLUMNS):
            raise ValueError(f"{path}: line 1: header {lines[0]!r}, expected {HEADER!r}")
        body = lines[1:]
        if not body:
            return cls.empty()
        width = len(COLUMNS)
        for i, line in enumerate(body):
            if line.count(",") != width - 1:
                raise ValueError(f"{path}: line {i + 2}: {line.count(',') + 1} fields, "
                                 f"expected {width}")
        # One split of the whole body, then strided column slices: far fewer Python objects
        # than a list per row.
        flat = ",".join(body).split(",")
        text_cols = [flat[j::width] for j in range(width)]

        def where(i: int, name: str) -> str:
            return f"{path}: line {i + 2}, column {name}"

        values: dict[str, NDArray[np.float64] | list[str]] = {}
        for j, name in enumerate(COLUMNS):
            col = text_cols[j]
            if name == "vehicle":
                names = [s.strip() for s in col]
                for i, s in enumerate(names):
                    if not s:
                        raise ValueError(f"{where(i, name)}: empty vehicle name")
                values[name] = names
                continue
            optional = name in _OPTIONAL
            if optional:
                col = [s if s.strip() else "nan" for s in col]
            try:
                arr = np.array(col, dtype=np.float64)
            except ValueError:
                # Slow path only to locate the offending field.
                for i, s in enumerate(col):
                    try:
                        float(s)
                    except ValueError:
                        raise ValueError(f"{where(i, name)}: not a number: {s!r}") from None
                raise
            bad = ~np.isfinite(arr) if not optional else np.isinf(arr)
            if np.any(bad):
                i = int(np.flatnonzero(bad)[0])
                raise ValueError(f"{where(i, name)}: not a finite number: {col[i]!r}")
            values[name] = arr
        tx, ty = values["target_x_m"], values["target_y_m"]
        half = np.isnan(np.asarray(tx)) != np.isnan(np.asarray(ty))
        if np.any(half):
            i = int(np.flatnonzero(half)[0])
            missing = "target_x_m" if np.isnan(np.asarray(tx)[i]) else "target_y_m"
            raise ValueError(f"{where(i, missing)}: empty while the other target column "
                             "is set")
        return cls.from_columns(**values)
