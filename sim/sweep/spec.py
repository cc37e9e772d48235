"""SWEEP.yaml: a base scenario, fixed edits and the axes of a Monte Carlo sweep (docs/sweeps.md).

::

    name: paper-gains
    scenario: ../paper.yaml          # relative to this file
    set: {duration_s: 500}           # fixed edits (the keys of sim scenario --set)
    seed: 18                         # the random axes' draws and each run's seed
    repeats: 1                       # runs per grid point (the random axes drawn per run)
    chunk_runs: 100                  # runs per batched simulation (a Dask task)
    axes:
      - {key: guidance.phase_gain_1_s, values: [0.002, 0.005, 0.01]}       # grid
      - {key: guidance.source_strength_m_s, linspace: [16, 30, 8]}         # grid
      - {key: wind.speed_m_s, uniform: [0, 5]}                             # random
      - {key: "vehicles[*].start.x_m", normal: [0, 20], offset: true}      # random, each vehicle

A key is a ``--set`` key path (``guidance.K``, ``wind_m_s``, ``vehicles[1].start.y_m``) or one
of the derived keys of ``DERIVED`` (target speed and heading, wind speed and heading, an
obstacle's shift). ``[*]`` expands to every element of the list (each drawn on its own).
``offset: true`` adds the value to the base scenario's. Runs: the grid axes' product (in the
order given, the last fastest) times ``repeats``; run i's seed is drawn from (seed, i), and
its random axes from that seed, so a run is reproducible alone.

Errors are one line each, naming the file and the key: ``my-sweep.yaml: axes[1].linspace:
...``.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from companion.config import ConfigError, load_yaml_mapping, validate
from sim.world.scenario import Scenario, apply_override, scenario_from_mapping

DERIVED = ("target.speed_m_s", "target.heading_deg", "wind.speed_m_s", "wind.heading_deg",
           "obstacles[I].shift_x_m", "obstacles[I].shift_y_m")
"""Keys that are not scenario keys: the constant-velocity target's speed and course (deg ENU),
the wind's speed and the direction it blows towards (deg ENU), and a translation of an
obstacle's points or centre (m); ``I`` an index or ``*``."""


class AxisConfig(BaseModel):
    """One axis: a key and exactly one of values / linspace (grid) or uniform / normal
    (random, drawn per run)."""

    model_config = ConfigDict(extra="forbid")

    key: str = Field(min_length=1)
    values: list[Any] | None = Field(None, min_length=1)
    linspace: tuple[float, float, int] | None = None
    uniform: tuple[float, float] | None = None
    normal: tuple[float, float] | None = None
    offset: bool = Field(False, description="add the value to the base scenario's")

    @model_validator(mode="after")
    def _one(self) -> AxisConfig:
        given = [k for k in ("values", "linspace", "uniform", "normal")
                 if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of values, linspace, uniform, normal "
                             f"(got {', '.join(given) or 'none'})")
        if self.linspace is not None and self.linspace[2] < 1:
            raise ValueError("linspace: [start, stop, count] needs count >= 1")
        if self.uniform is not None and not self.uniform[0] <= self.uniform[1]:
            raise ValueError("uniform: [low, high] needs low <= high")
        if self.normal is not None and not self.normal[1] >= 0:
            raise ValueError("normal: [mean, std] needs std >= 0")
        return self

    @property
    def is_grid(self) -> bool:
        return self.values is not None or self.linspace is not None

    def grid(self) -> list[Any]:
        if self.values is not None:
            return list(self.values)
        assert self.linspace is not None
        lo, hi, count = self.linspace
        return [float(v) for v in np.linspace(lo, hi, count)]

    def draw(self, rng: np.random.Generator) -> float:
        if self.uniform is not None:
            return float(rng.uniform(*self.uniform))
        assert self.normal is not None
        return float(rng.normal(*self.normal))


class SweepConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = "sweep"
    scenario: str = Field(min_length=1, description="base scenario YAML, relative to this file")
    set: dict[str, Any] = Field(default_factory=dict,
                                description="fixed edits: --set key path -> YAML value")
    seed: int = 0
    repeats: int = Field(1, ge=1)
    chunk_runs: int = Field(100, ge=1, le=100_000)
    axes: list[AxisConfig] = Field(min_length=1)

    @model_validator(mode="after")
    def _unique(self) -> SweepConfig:
        keys = [a.key for a in self.axes]
        dup = sorted({k for k in keys if keys.count(k) > 1})
        if dup:
            raise ValueError(f"axes: duplicate keys {dup}")
        return self


@dataclass(frozen=True)
class Run:
    """One run of a sweep: its index, seed, the values of its axes (expanded keys) and the
    ``--set`` edits that make it from the base scenario (``sim scenario BASE --set ...``)."""

    index: int
    seed: int
    params: dict[str, Any]
    sets: tuple[str, ...]


@dataclass(frozen=True)
class Sweep:
    config: SweepConfig
    source: str
    base_path: Path
    base: dict[str, Any]
    """The base scenario mapping with the fixed ``set:`` edits applied."""
    sha256: str
    """Of the SWEEP.yaml bytes and the base scenario file's (a changed file refuses a rerun)."""

    @property
    def name(self) -> str:
        return self.config.name

    def runs(self) -> list[Run]:
        """Every run, in index order (module docstring)."""
        cfg = self.config
        grid_axes = [a for a in cfg.axes if a.is_grid]
        random_axes = [a for a in cfg.axes if not a.is_grid]
        points = list(itertools.product(*(a.grid() for a in grid_axes)))
        out = []
        for index, (point, _rep) in enumerate(itertools.product(points, range(cfg.repeats))):
            seed = run_seed(cfg.seed, index)
            rng = np.random.default_rng(seed)
            edits: list[tuple[str, Any]] = []
            params: dict[str, Any] = {}
            for axis, value in zip(grid_axes, point, strict=True):
                for key in self._expand(axis.key):
                    edits.append((key, value))
            for axis in random_axes:
                for key in self._expand(axis.key):
                    edits.append((key, axis.draw(rng)))
            sets: list[str] = []
            offsets = {a.key: a.offset for a in cfg.axes}
            for key, value in edits:
                axis_key = next(a.key for a in cfg.axes if key in self._expand(a.key))
                plain_value = _plain(value)
                params[key] = plain_value
                sets.extend(self._assignments(key, plain_value, offsets[axis_key], params))
            out.append(Run(index, seed, params, tuple(sets)))
        return out

    def scenario(self, run: Run) -> Scenario:
        data = copy.deepcopy(self.base)
        for assignment in run.sets:
            apply_override(data, assignment)
        return scenario_from_mapping(data, f"{self.source} run {run.index}")

    def _expand(self, key: str) -> list[str]:
        if "[*]" not in key:
            return [key]
        head, _, tail = key.partition("[*]")
        node = _get(self.base, head)
        count = len(node) if isinstance(node, list) else 0
        return [k for i in range(count) for k in self._expand(f"{head}[{i}]{tail}")]

    def _assignments(self, key: str, value: Any, offset: bool,
                     params: dict[str, Any]) -> list[str]:
        """The real scenario edits for one (expanded) axis key."""
        base = self.base
        if key in ("target.speed_m_s", "target.heading_deg"):
            vx, vy = _get(base, "target.velocity_m_s")
            speed, course = math.hypot(vx, vy), math.degrees(math.atan2(vy, vx))
            if key == "target.speed_m_s":
                speed = speed + value if offset else value
                course = params.get("target.heading_deg", course)
            else:
                course = course + value if offset else value
                speed = params.get("target.speed_m_s", speed)
            c = math.radians(course)
            return [f"target.velocity_m_s=[{speed * math.cos(c)!r}, {speed * math.sin(c)!r}]"]
        if key in ("wind.speed_m_s", "wind.heading_deg"):
            wx, wy = base.get("wind_m_s") or (0.0, 0.0)
            speed, course = math.hypot(wx, wy), math.degrees(math.atan2(wy, wx))
            if key == "wind.speed_m_s":
                speed = speed + value if offset else value
                course = params.get("wind.heading_deg", course)
            else:
                course = course + value if offset else value
                speed = params.get("wind.speed_m_s", speed)
            c = math.radians(course)
            return [f"wind_m_s=[{speed * math.cos(c)!r}, {speed * math.sin(c)!r}]"]
        if key.endswith((".shift_x_m", ".shift_y_m")) and key.startswith("obstacles["):
            head = key.rpartition(".")[0]
            ob = _get(base, head)
            out = []
            for name in ("points_m", "center_m"):
                pts = ob.get(name)
                if pts is None:
                    continue
                # Both shifts of this obstacle so far, from the base points (a later
                # assignment for the other shift replaces this one).
                shift = (params.get(f"{head}.shift_x_m", 0.0),
                         params.get(f"{head}.shift_y_m", 0.0))
                if name == "points_m":
                    moved = [[float(p[0]) + shift[0], float(p[1]) + shift[1]] for p in pts]
                else:
                    moved = [float(pts[0]) + shift[0], float(pts[1]) + shift[1]]
                out.append(f"{head}.{name}={moved!r}")
            return out
        if offset:
            current = _safe_get(base, key)
            if isinstance(current, int | float) and not isinstance(current, bool) \
                    and isinstance(value, int | float):
                value = current + value
            else:
                raise ConfigError(self.source, [f"axes: {key}: offset needs a number in the "
                                                "base scenario"])
        return [f"{key}={_yaml(value)}"]


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    return value


def _yaml(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_yaml(v) for v in value) + "]"
    if isinstance(value, str):
        return value
    return repr(value) if not isinstance(value, bool) else str(value).lower()


def _get(data: Any, key: str) -> Any:
    node = data
    for token in key.replace("]", "").split("."):
        name, *indices = token.split("[")
        if name:
            node = node[name]
        for index in indices:
            node = node[int(index)]
    return node


def run_seed(seed: int, index: int) -> int:
    """Run ``index``'s seed, from the sweep's seed (stable across versions of numpy)."""
    digest = hashlib.sha256(f"{seed}:{index}".encode()).digest()
    return int.from_bytes(digest[:4], "little")


def load_sweep(path: str | Path) -> Sweep:
    """Load and check SWEEP.yaml: the schema, the base scenario and every axis key (one run
    of each axis' first value is validated). Raises ConfigError naming file and key."""
    path = Path(path)
    source = str(path)
    data = load_yaml_mapping(path)
    cfg = validate(SweepConfig, data, source)
    base_path = (path.parent / cfg.scenario)
    if not base_path.is_file():
        raise ConfigError(source, [f"scenario: no such file {str(base_path)!r}"])
    base = load_yaml_mapping(base_path)
    for key, value in cfg.set.items():
        try:
            apply_override(base, f"{key}={_yaml(value)}")
        except ConfigError as exc:
            raise ConfigError(source, [f"set.{key}: " + p.split(": ", 1)[-1]
                                       for p in exc.problems]) from None
    digest = hashlib.sha256(path.read_bytes() + b"\0" + base_path.read_bytes()).hexdigest()
    sweep = Sweep(cfg, source, base_path, base, digest)
    try:
        scn = scenario_from_mapping(copy.deepcopy(base), str(base_path))
    except ConfigError as exc:
        raise ConfigError(source, [f"scenario ({base_path}): {p}" for p in exc.problems]) \
            from None
    if (refusal := scn.kinematic_refusal()) is not None:  # (a batched step would fly it
        raise ConfigError(source, [f"scenario ({base_path}): {refusal}"])  # without)
    for i, axis in enumerate(cfg.axes):
        _check_axis(sweep, i, axis)
    return sweep


def _check_axis(sweep: Sweep, i: int, axis: AxisConfig) -> None:
    where = f"axes[{i}].key"
    key = axis.key
    derived = key in DERIVED[:4] or (key.startswith("obstacles[")
                                     and key.endswith((".shift_x_m", ".shift_y_m")))
    try:
        keys = sweep._expand(key)
    except (KeyError, IndexError, TypeError, ValueError):
        raise ConfigError(sweep.source, [f"{where}: {key}: no such key in the base "
                                         "scenario"]) from None
    if not keys:
        raise ConfigError(sweep.source, [f"{where}: {key}: [*] matches nothing"])
    if key.startswith("target.") and derived and \
            _safe_get(sweep.base, "target.velocity_m_s") is None:
        raise ConfigError(sweep.source, [f"{where}: {key} needs a constant-velocity target "
                                         "(target.velocity_m_s)"])
    value = axis.grid()[0] if axis.is_grid else axis.draw(np.random.default_rng(0))
    params: dict[str, Any] = {}
    data = copy.deepcopy(sweep.base)
    try:
        for k in keys:
            if not derived and _safe_get(sweep.base, k) is None and \
                    not k.startswith("guidance."):
                raise ConfigError(sweep.source, [f"{where}: {k}: no such key in the base "
                                                 "scenario"])
            params[k] = value
            for assignment in sweep._assignments(k, value, axis.offset, params):
                apply_override(data, assignment)
        scenario_from_mapping(data, sweep.source)
    except ConfigError as exc:
        reason = exc.problems[0] if exc.problems else "invalid"
        if reason.startswith("axes"):
            raise
        raise ConfigError(sweep.source, [f"axes[{i}]: {key}={value!r}: {reason}"]) from None


def _safe_get(data: Any, key: str) -> Any:
    try:
        return _get(data, key)
    except (KeyError, IndexError, TypeError, ValueError):
        return None
