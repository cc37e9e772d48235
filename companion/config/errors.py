"""Loading YAML and turning validation failures into one clear line per problem.

Every message names the file, the key path and the reason, e.g.
``configs/paper.yaml: vehicles[1].start.x_m: Input should be a valid number``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)


class ConfigError(ValueError):
    """A configuration file is unreadable or invalid. ``problems`` holds one line each."""

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = problems
        super().__init__("\n".join(f"{source}: {p}" for p in problems))


def _key_path(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def validate(model: type[M], data: Any, source: str) -> M:
    """Validate ``data`` against ``model``; raise ConfigError naming every bad key."""
    try:
        return model.model_validate(data)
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


def load_yaml_mapping(path: str | Path) -> dict[str, Any]:
    """Read a YAML file whose top level must be a mapping."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(p), [f"cannot read: {exc.strerror or exc}"]) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        reason = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(str(p), [f"{where}invalid YAML: {reason}"]) from None
    if not isinstance(data, dict):
        raise ConfigError(str(p), ["(top level): expected a mapping of keys"])
    return data
