"""Loading YAML and turning validation failures into one clear line per problem.

Every message names the file, the key path and the reason, e.g.
``configs/paper.yaml: vehicles[1].start.x_m: Input should be a valid number``.

Hostile files get the same treatment (tests/test_fuzz_config.py): a key or reason with a line
break or a control character is quoted, so every problem stays one line; NaN and infinities
(``.nan``, ``.inf``, ``1.0e999``) are refused wherever they stand, naming the key, listed with
the file's other problems; an unknown key suggests the nearest known one (``did you mean
altitude_m?``, :mod:`difflib` over the model's keys at that place); YAML the
parser cannot build (a date that does not exist, a 5000-digit integer, nesting thousands deep,
text that is not UTF-8) is a ConfigError like any other invalid YAML; at most
:data:`MAX_PROBLEMS` problems are listed.
"""

from __future__ import annotations

import difflib
import math
from pathlib import Path
from types import UnionType
from typing import Annotated, Any, TypeVar, Union, get_args, get_origin

import yaml
from pydantic import BaseModel, ValidationError

from companion.errors import CompanionError

M = TypeVar("M", bound=BaseModel)

MAX_PROBLEMS = 20
"""Problems listed per file; the rest are counted in one more line."""


class ConfigError(CompanionError, ValueError):
    """A configuration file is unreadable or invalid. ``problems`` holds one line each.

    Every line of the message is ``SOURCE: PROBLEM``; ``sources`` (one per problem) names
    another source for some of them (``--set KEY=VALUE`` for a key a command line set)."""

    def __init__(self, source: str, problems: list[str], *,
                 sources: list[str] | None = None) -> None:
        origins = [one_line(s) for s in sources] if sources is not None else []
        problems = [one_line(p) for p in problems] or ["invalid"]
        if len(problems) > MAX_PROBLEMS:
            more = len(problems) - MAX_PROBLEMS
            problems = [*problems[:MAX_PROBLEMS], f"(and {more} more problems)"]
        source = one_line(source)
        origins = (origins + [source] * len(problems))[:len(problems)]
        self.source = source
        self.problems = problems
        self.sources = origins
        super().__init__("\n".join(self.lines()))

    def lines(self) -> list[str]:
        """``SOURCE: PROBLEM``, one per problem."""
        return [f"{s}: {p}" for s, p in zip(self.sources, self.problems, strict=True)]

    def report(self, prefix: str) -> str:
        """The message with ``prefix: `` on every line (what a command prints)."""
        return "\n".join(f"{prefix}: {line}" for line in self.lines())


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


def _non_finite(data: Any) -> list[tuple[tuple[int | str, ...], str]]:
    """(loc, ``key.path: ...``) for every NaN or infinity in ``data`` (the first
    MAX_PROBLEMS)."""
    if not _has_non_finite(data):
        return []
    problems: list[tuple[tuple[int | str, ...], str]] = []
    stack: list[tuple[Any, tuple[int | str, ...]]] = [(data, ())]
    seen: set[int] = set()
    while stack and len(problems) <= MAX_PROBLEMS:
        value, loc = stack.pop()
        if isinstance(value, float):
            if not math.isfinite(value):
                problems.append((loc, f"{_key_path(loc)}: must be a finite number (not "
                                      f"{value}: no NaN or infinity)"))
            continue
        if not isinstance(value, dict | list | tuple) or id(value) in seen:
            continue
        seen.add(id(value))
        items = value.items() if isinstance(value, dict) else enumerate(value)
        pairs = [(v, (*loc, k if isinstance(k, int | str) else str(k))) for k, v in items]
        stack.extend(reversed(pairs))
    return problems


def key_path(loc: tuple[int | str, ...]) -> str:
    """A key path as every message writes it: ``vehicles[1].start.x_m``."""
    return _key_path(loc)


def _unwrap(tp: Any) -> Any:
    """The part of an annotation that holds keys: a model, a list's item, a dict's value."""
    for _ in range(8):
        origin = get_origin(tp)
        if origin is Annotated:
            tp = get_args(tp)[0]
        elif origin in (Union, UnionType):
            args = [a for a in get_args(tp) if a is not type(None)]
            tp = next((a for a in args if get_origin(a) is not None
                       or (isinstance(a, type) and issubclass(a, BaseModel))),
                      args[0] if args else None)
        else:
            return tp
    return tp


def _model_at(model: type[BaseModel], loc: tuple[int | str, ...]) -> type[BaseModel] | None:
    """The model class that holds the mapping at ``loc`` (pydantic's own tags skipped)."""
    tp: Any = model
    for part in loc:
        tp = _unwrap(tp)
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            if isinstance(part, str) and part in tp.model_fields:
                tp = tp.model_fields[part].annotation
            continue  # a union member's tag ("function-after[...]", "literal[...]")
        origin, args = get_origin(tp), get_args(tp)
        if origin in (list, tuple, set, frozenset) and args:
            tp = args[0]
        elif origin is dict and len(args) == 2:
            tp = args[1]
        else:
            return None
    tp = _unwrap(tp)
    return tp if isinstance(tp, type) and issubclass(tp, BaseModel) else None


def unknown_key_message(model: type[BaseModel] | None, key: object) -> str:
    """``unknown key (did you mean altitude_m?)``: the nearest of the model's keys, or the
    list of them when none is near."""
    if model is None:
        return "unknown key"
    known = list(model.model_fields)
    near = difflib.get_close_matches(str(key), known, n=1, cutoff=0.6)
    if near:
        return f"unknown key (did you mean {near[0]}?)"
    return f"unknown key (the keys here: {', '.join(known)})"


def _loc_of(err: Any) -> tuple[int | str, ...]:
    """The user's keys of an error's loc: pydantic's union member and validator tags dropped."""
    return tuple(p for p in err["loc"] if not (isinstance(p, str) and
                                               (p.startswith("function-") or "[" in p)))


def validate(model: type[M], data: Any, source: str) -> M:
    """Validate ``data`` against ``model``; raise ConfigError naming every bad key.

    A NaN or an infinity is one problem naming its key, listed with the file's other problems
    (an error pydantic reports at that key, or above it, is left out: the number is the
    reason); an unknown key suggests the nearest known one."""
    non_finite = _non_finite(data)
    bad_locs = [loc for loc, _ in non_finite]
    problems = [p for _, p in non_finite]
    try:
        validated = model.model_validate(data)
    except ValidationError as exc:
        for err in exc.errors():
            loc = _loc_of(err)
            if any(bad[:len(loc)] == loc for bad in bad_locs):
                continue  # at (or above) a non-finite number: the number says why
            if err["type"] == "extra_forbidden" and loc:
                msg = unknown_key_message(_model_at(model, err["loc"][:-1]), loc[-1])
            else:
                msg = err["msg"].removeprefix("Value error, ")
            problems.append(f"{_key_path(loc)}: {msg}")
        raise ConfigError(source, problems) from None
    except (ArithmeticError, TypeError):
        # A validator that does arithmetic on a non-finite number (int(inf)); the numbers
        # themselves are the problem.
        if not problems:
            raise
        raise ConfigError(source, problems) from None
    if problems:
        raise ConfigError(source, problems)
    # Strings become numbers too ("1e999" is a string in YAML, then a float: inf).
    non_finite = _non_finite(validated.model_dump())
    if non_finite:
        raise ConfigError(source, [p for _, p in non_finite])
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
