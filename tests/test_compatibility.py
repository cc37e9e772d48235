"""What a user touches stays put: the CLI commands and flags, the config keys of the companion
and of a scenario, the systemd unit's command line and ``companion.guidance``'s public names,
pinned in tests/compat/surface.json. Written before the restructuring (issue 15) so that the
moves are checked against the surface as it was; a deliberate change of the surface rewrites
the pin (``python -m tests.test_compatibility --write``) in the same commit, where a reviewer
sees it."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
PIN = ROOT / "tests" / "compat" / "surface.json"


def _parser_surface(parser: argparse.ArgumentParser) -> dict[str, Any]:
    options: list[str] = []
    positionals: list[str] = []
    commands: dict[str, Any] = {}
    for action in parser._actions:  # (argparse has no public walk of its actions)
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                commands[name] = _parser_surface(sub)
        elif action.option_strings:
            options.extend(action.option_strings)
        else:
            positionals.append(str(action.dest))
    out: dict[str, Any] = {"options": sorted(options), "positionals": positionals}
    if commands:
        out["commands"] = commands
    return out


def _schema_paths(schema: dict[str, Any]) -> list[str]:
    defs = schema.get("$defs", {})
    paths: set[str] = set()

    def resolve(node: dict[str, Any]) -> list[dict[str, Any]]:
        if "$ref" in node:
            return resolve(defs[node["$ref"].rsplit("/", 1)[-1]])
        found = [node]
        for key in ("anyOf", "oneOf", "allOf"):
            for option in node.get(key, []):
                found.extend(resolve(option))
        if isinstance(node.get("items"), dict):
            found.extend(resolve(node["items"]))
        if isinstance(node.get("additionalProperties"), dict):
            found.extend(resolve(node["additionalProperties"]))
        return found

    def walk(node: dict[str, Any], prefix: str, depth: int) -> None:
        if depth > 12:
            return
        for part in resolve(node):
            for name, child in part.get("properties", {}).items():
                path = f"{prefix}.{name}" if prefix else name
                paths.add(path)
                walk(child, path, depth + 1)

    walk(schema, "", 0)
    return sorted(paths)


def surface() -> dict[str, Any]:
    from companion import guidance  # noqa: PLC0415 (imports for this check only)
    from companion.cli import build_parser as companion_parser  # noqa: PLC0415
    from companion.config.companion import CompanionConfig  # noqa: PLC0415
    from sim.cli import build_parser as sim_parser  # noqa: PLC0415
    from sim.world.scenario import ScenarioConfig  # noqa: PLC0415

    unit = (ROOT / "scripts" / "companion.service").read_text(encoding="utf-8")
    return {
        "cli": {"companion": _parser_surface(companion_parser()),
                "sim": _parser_surface(sim_parser())},
        "config_keys": {"companion": _schema_paths(CompanionConfig.model_json_schema()),
                        "scenario": _schema_paths(ScenarioConfig.model_json_schema())},
        "systemd_exec": [line for line in unit.splitlines() if line.startswith("Exec")],
        "guidance_names": sorted(guidance.__all__),
    }


def test_the_user_facing_surface_is_the_pinned_one() -> None:
    pinned = json.loads(PIN.read_text(encoding="utf-8"))
    now = surface()
    for section in pinned:
        assert now.get(section) == pinned[section], (
            f"{section} differs from {PIN.relative_to(ROOT)}: a user-facing change; if it is "
            "meant, rewrite the pin with `python -m tests.test_compatibility --write`")
    assert sorted(now) == sorted(pinned)


def test_the_pin_is_not_empty() -> None:
    pinned = json.loads(PIN.read_text(encoding="utf-8"))
    assert "run" in pinned["cli"]["companion"]["commands"]
    assert {"fleet", "faults", "stub"} <= set(pinned["cli"]["sim"]["commands"])
    assert "bus.state_hz" in pinned["config_keys"]["companion"]
    assert len(pinned["guidance_names"]) > 5


if __name__ == "__main__":
    if sys.argv[1:] == ["--write"]:
        PIN.parent.mkdir(parents=True, exist_ok=True)
        PIN.write_text(json.dumps(surface(), indent=1, sort_keys=True) + "\n", encoding="utf-8")
        print(f"wrote {PIN}")
    else:
        print(json.dumps(surface(), indent=1, sort_keys=True))
