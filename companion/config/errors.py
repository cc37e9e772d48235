"""Loading YAML and turning validation failures into one clear line per problem.

Every message names the file, the key path and the reason, e.g.
``configs/paper.yaml: vehicles[1].start.x_m: Input should be a valid number``.

Hostile files get the same treatment (tests/test_fuzz_config.py): a key or reason with a line
break or a control character is quoted, so every problem stays one line; NaN and infinities
(``.nan``, ``.inf``, ``1.0e999``) are refused wherever they stand, naming the key; YAML the
parser cannot build (a date that does not exist, a 5000-digit integer, nesting thousands deep,
text that is not UTF-8) is a ConfigError like any other invalid YAML; at most
:data:`MAX_PROBLEMS` problems are listed.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from companion.errors import CompanionError

M = TypeVar("M", bound=BaseModel)

MAX_PROBLEMS = 20
"""Problems listed per file; the rest are counted in one more line."""


class ConfigError(CompanionError, ValueError):
    """A configuration file is unreadable or invalid. ``problems`` holds one line each."""

    def __init__(self, source: str, problems: list[str]) -> None:
        problems = [one_line(p) for p in problems] or ["invalid"]
        if len(problems) > MAX_PROBLEMS:
            more = len(problems) - MAX_PROBLEMS
            problems = [*problems[:MAX_PROBLEMS], f"(and {more} more problems)"]
        source = one_line(source)
        self.source = source
        self.problems = problems
        super().__init__("\n".join(f"{source}: {p}" for p in problems))


def one_line(text: str, limit: int = 300) -> str:
    """``text`` as one printable line: control characters and line breaks escaped, cut."""
    if not text.isprintable():
        text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _key(part: object) -> str:
    """A key as the user wrote it; quoted when it would not read as one (``'a\\nb'``, ``''``,
    ``' x'``), so that a hostile key cannot break the one-line message."""
    text = str(part)
    if not isinstance(part, str) or not text or not text.isprintable() \
            or text.strip() != text or any(c in text for c in ".[]'\""):
        return one_line(repr(part), 80)
    return one_line(text, 80)


def _key_path(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + _key(part)
    return out or "(top level)"


def _has_non_finite(data: Any) -> bool:
    """Whether a NaN or an infinity is anywhere in ``data`` (iterative: a hostile file may
    nest thousands deep or refer to itself through an alias)."""
    stack: list[Any] = [data]
    seen: set[int] = set()
    while stack:
        value = stack.pop()
        if isinstance(value, float):
            if value - value != 0.0:  # NaN and +-inf (inf - inf is NaN)
                return True
        elif isinstance(value, dict | list | tuple) and id(value) not in seen:
            seen.add(id(value))
            stack.extend(value.values() if isinstance(value, dict) else value)
    return False


def _non_finite(data: Any) -> list[str]:
    """``key.path: ...`` for every NaN or infinity in ``data`` (the first MAX_PROBLEMS)."""
    if not _has_non_finite(data):
        return []
    problems: list[str] = []
    stack: list[tuple[Any, tuple[int | str, ...]]] = [(data, ())]
    seen: set[int] = set()
    while stack and len(problems) <= MAX_PROBLEMS:
        value, loc = stack.pop()
        if isinstance(value, float):
            if not math.isfinite(value):
                problems.append(f"{_key_path(loc)}: must be a finite number, not {value}")
            continue
        if not isinstance(value, dict | list | tuple) or id(value) in seen:
            continue
        seen.add(id(value))
        items = value.items() if isinstance(value, dict) else enumerate(value)
        pairs = [(v, (*loc, k if isinstance(k, int | str) else str(k))) for k, v in items]
        stack.extend(reversed(pairs))
    return problems


def validate(model: type[M], data: Any, source: str) -> M:
    """Validate ``data`` against ``model``; raise ConfigError naming every bad key."""
    non_finite = _non_finite(data)
    if non_finite:
        raise ConfigError(source, non_finite)
    try:
        validated = model.model_validate(data)
    except ValidationError as exc:
        problems = []
        for err in exc.errors():
            # pydantic reports the failing union member or validator name in loc; keep only
            # the user's keys.
            loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and
                                                      (p.startswith("function-") or "[" in p)))
            msg = err["msg"].removeprefix("Value error, ")
            problems.append(f"{_key_path(loc)}: {msg}")
        raise ConfigError(source, problems) from None
    # Strings become numbers too ("1e999" is a string in YAML, then a float: inf).
    non_finite = _non_finite(validated.model_dump())
    if non_finite:
        raise ConfigError(source, non_finite)
    return validated


def load_yaml_mapping(path: str | Path) -> dict[str, Any]:
    """Read a YAML file whose top level must be a mapping."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(p), [f"cannot read: {exc.strerror or exc}"]) from None
    except UnicodeDecodeError as exc:
        raise ConfigError(str(p), [f"not UTF-8 text (byte {exc.start})"]) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        reason = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(str(p), [f"{where}invalid YAML: {reason}"]) from None
    except RecursionError:
        raise ConfigError(str(p), ["invalid YAML: nested too deeply"]) from None
    except (ValueError, TypeError, OverflowError) as exc:
        # PyYAML builds some scalars with Python's own constructors: a date that does not
        # exist (2026-02-30), an integer beyond Python's 4300-digit conversion limit.
        reason = str(exc).split(":")[0] if "digits" in str(exc) else str(exc)
        raise ConfigError(str(p), [f"invalid YAML value: {reason}"]) from None
    if not isinstance(data, dict):
        raise ConfigError(str(p), ["(top level): expected a mapping of keys"])
    return data
