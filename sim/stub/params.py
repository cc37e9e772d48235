"""The stub's parameter table: typed specs, native values, the personality's wire encoding.

Values are stored natively (int or float); ``companion.mavlink.params`` does the integer
encoding on the way in and out, byte-wise for PX4 and C-cast for ArduPilot (the personality's
``param_encoding``). Out-of-range or non-finite sets are refused (the reply then carries the
unchanged value, which is how a client sees the refusal).
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Protocol

from companion.mavlink.enums import MavParamType
from companion.mavlink.params import ParamEncoding, decode_param_value, encode_param_value


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (<= 16 chars), type, default and allowed range."""

    name: str
    param_type: MavParamType
    default: float
    min_value: float = -math.inf
    max_value: float = math.inf
    description: str = ""


class ParamStore:
    """Ordered parameters with native values."""

    def __init__(self, specs: Iterable[ParamSpec],
                 encoding: ParamEncoding = ParamEncoding.BYTEWISE) -> None:
        self.encoding = encoding
        self._specs: dict[str, ParamSpec] = {}
        self._values: dict[str, float | int] = {}
        for spec in specs:
            if spec.name in self._specs:
                raise ValueError(f"duplicate parameter {spec.name}")
            self._specs[spec.name] = spec
            self._values[spec.name] = self._native(spec, spec.default)
        self._order = list(self._specs)
        self.version = 0
        """Bumped on every change, so readers can cache derived settings."""

    @staticmethod
    def _native(spec: ParamSpec, value: float) -> float | int:
        return float(value) if spec.param_type is MavParamType.REAL32 else round(value)

    def __contains__(self, name: str) -> bool:
        return name in self._specs

    def __len__(self) -> int:
        return len(self._order)

    def names(self) -> list[str]:
        return list(self._order)

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def index_of(self, name: str) -> int:
        return self._order.index(name)

    def name_at(self, index: int) -> str | None:
        return self._order[index] if 0 <= index < len(self._order) else None

    def get(self, name: str) -> float:
        return float(self._values[name])

    def get_int(self, name: str) -> int:
        return int(self._values[name])

    def wire_value(self, name: str) -> float:
        return encode_param_value(self._values[name], self._specs[name].param_type,
                                  self.encoding)

    def set_native(self, name: str, value: float) -> str | None:
        """Set a native value; returns a refusal reason or None."""
        spec = self._specs.get(name)
        if spec is None:
            return "unknown_param"
        if not math.isfinite(value):
            return "non_finite"
        if not spec.min_value <= value <= spec.max_value:
            return "out_of_range"
        native = self._native(spec, value)
        if native != self._values[name]:
            self._values[name] = native
            self.version += 1
        return None

    def set_wire(self, name: str, wire_value: float) -> str | None:
        """Set from a PARAM_SET float (decoded with the stored type); refusal reason or None."""
        spec = self._specs.get(name)
        if spec is None:
            return "unknown_param"
        try:
            native = decode_param_value(wire_value, spec.param_type, self.encoding)
        except ValueError:
            return "non_finite" if not math.isfinite(wire_value) else "out_of_range"
        return self.set_native(name, native)

    def override_error(self, name: str, value: float, where: str) -> str | None:
        """Why a start-up override NAME=VALUE cannot be applied (one line naming the
        parameter; ``where`` names the autopilot and airframe), or None if it can."""
        spec = self._specs.get(name)
        if spec is None:
            close = difflib.get_close_matches(name, self._order, n=1)
            hint = f" (did you mean {close[0]}?)" if close else ""
            return f"--param {name}={value:g}: unknown parameter for {where}{hint}"
        if not math.isfinite(value):
            return f"--param {name}={value:g}: not a finite number"
        if not spec.min_value <= value <= spec.max_value:
            what = f" ({spec.description})" if spec.description else ""
            return (f"--param {name}={value:g}: out of range for {where}: "
                    f"{spec.min_value:g}..{spec.max_value:g}{what}")
        return None

    def apply_overrides(self, overrides: Mapping[str, float], where: str) -> None:
        """Set start-up overrides; ValueError (with :meth:`override_error`'s line) on the first
        that cannot be applied."""
        for name, value in overrides.items():
            error = self.override_error(name, value, where)
            if error is not None:
                raise ValueError(error)
            self.set_native(name, value)


class ParamReader(Protocol):
    """What the vehicle core reads: values by the stub's internal (PX4) names."""

    @property
    def version(self) -> int: ...

    def get(self, name: str) -> float: ...

    def get_int(self, name: str) -> int: ...


@dataclass(frozen=True)
class Alias:
    """An internal name served by another autopilot's parameter: ``native * scale``."""

    native: str
    scale: float = 1.0


@dataclass(frozen=True)
class Derived:
    """An internal name computed from several native parameters (``compute(store)``)."""

    compute: Callable[[ParamStore], float]


class ParamView:
    """The internal (PX4) names over another autopilot's table: an :class:`Alias` reads the
    native parameter (with its unit scale), a :class:`Derived` computes from the table, a
    number is a fixed value (no such parameter on that autopilot), and a name in none of them
    reads the native table directly."""

    def __init__(self, store: ParamStore, mapping: dict[str, Alias | Derived | float]) -> None:
        self.store = store
        self.mapping = mapping

    @property
    def version(self) -> int:
        return self.store.version

    def get(self, name: str) -> float:
        target = self.mapping.get(name)
        if target is None:
            return self.store.get(name)
        if isinstance(target, Alias):
            return self.store.get(target.native) * target.scale
        if isinstance(target, Derived):
            return float(target.compute(self.store))
        return float(target)

    def get_int(self, name: str) -> int:
        return round(self.get(name))
