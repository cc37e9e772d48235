"""Fuzzing the config loaders: the companion config and the simulator's scenario.

Surface: a file a user (or an attacker with write access to /etc) hands the companion. The
loaders are ``companion.cli._load_config`` (``load_yaml_mapping`` + ``validate`` against
``CompanionConfig``; what ``companion run`` and ``check-config`` use), then the service built
from it (``FleetService``, what ``run`` does next), and ``sim.world.scenario.load_scenario`` for the
scenario files. The contract: a valid config (holding only finite numbers, and from which the
service can be built) or a :class:`companion.config.ConfigError` whose every line starts with
the file's name and is one problem naming the key (or the YAML line); never another exception.

Inputs are mutations of ``configs/companion-example.yaml``, ``configs/paper.yaml`` and
``configs/mixed-fleet.yaml``, on three levels, because PyYAML's pure-Python parser costs about
3 ms for one of those files and the default tier is 100 000 inputs (in a few minutes):

* data (87 %): the parsed file with leaves replaced by hostile values of every type YAML can
  produce (NaN, infinities, 400-digit integers, dates, bytes, deep or self-referencing lists,
  huge strings), keys dropped, added or renamed, then validated as the loader does;
* section text (10 %): one top-level section's YAML text mutated (hostile tokens such as
  ``.nan``, ``1e999``, ``2026-02-30``, ``!!binary``, ``*alias``, an anchors bomb, a line
  damaged byte by byte), written to a file and read by the real loader, merged into the rest;
* whole text (3 %, 3 000 per default run): the whole file mutated and loaded by the real
  loader from disk.

A handful of hostile files also go through the ``companion check-config`` and ``run`` command
lines (a subprocess each): exit code 2 and one clear line on stderr.
"""

from __future__ import annotations

import datetime
import math
import random
import re
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml
from pydantic import BaseModel

from companion.cli import _load_config
from companion.config import ConfigError, load_yaml_mapping, validate
from companion.config.companion import CompanionConfig
from companion.fleet.service import FleetService
from sim.world.scenario import load_scenario, scenario_from_mapping
from tests.helpers.fuzz import (
    DEFAULT_INPUTS,
    REPO,
    SLOW_INPUTS,
    corpus_files,
    fuzz_seed,
    hostile_float,
    input_count,
    mutate_text,
    run_fuzz,
)

BASES = {"companion": REPO / "configs" / "companion-example.yaml",
         "paper": REPO / "configs" / "paper.yaml",
         "mixed": REPO / "configs" / "mixed-fleet.yaml"}
DATA_SHARE = 0.87
SECTION_SHARE = 0.10
"""The rest (3 %) are whole files: PyYAML's pure-Python parser takes ~3 ms per file."""
_TMP = "/dev/shm" if Path("/dev/shm").is_dir() else None
"""Inputs are written to tmpfs when there is one (a file per input)."""
BOMB = "\n".join(["bomb0: &a0 [x, x, x, x, x, x, x, x, x]"]
                 + [f"bomb{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 9)])
YAML_TOKENS = (
    ".nan", ".NaN", ".inf", "-.inf", "1e999", "1.0e999", "-1.0e999", "1.0e308", "-0", "-0.0",
    "0x7fffffff", "0o777", "0b101", "1_000", "9" * 5000, "1" + "0" * 400, "~", "null", "yes",
    "no", "on", "off", "''", '""', "2026-02-30", "2026-12-12", "2026-12-12T25:00:00Z",
    "12:30:00", "!!binary AAAA", "!!binary ???", "!!python/object:os.system", "!!float abc",
    "!!int x", "!!str", "!!set {a, b}", "!!omap [a: 1]", "&a [1, 2]", "*a", "*undefined",
    "<<: *a", "[" * 60, "]", "{", "}", "'unterminated", '"\\x"', "|", ">", "- - - -",
    "? complex", "%YAML 1.1", "---", "...", "\t", "key: value: other", "a: b\n  c: d",
    BOMB, "&r [*r]",
    "[1, 2, 3]", "{x: 1}", "-1", "0", "1", "1e-320", "100000000000", "-100000000000",
    "\x00", "\ufeff", "\u2028", "x" * 3000, "'\\n'", '"a\\nb"', '"a\\nb": 1',
)


DEEP_TOKENS = ("[" * 700 + "]" * 700, "{a: " * 600 + "1" + "}" * 600, "- " * 400 + "x")
"""Nesting deep enough to exhaust PyYAML's recursive composer (a RecursionError before the
fix). Rare (1 % of text inputs): PyYAML's scanner is quadratic in the flow depth, ~10 ms each."""


def _strip_comments(text: str) -> str:
    out = []
    for line in text.splitlines():
        if line.lstrip().startswith("#"):
            continue
        kept = re.sub(r"\s+#.*$", "", line)
        if kept.strip():
            out.append(kept)
    return "\n".join(out) + "\n"


def _sections(text: str) -> dict[str, str]:
    """Top-level key -> its YAML text (the key's line and the indented lines after it)."""
    out: dict[str, list[str]] = {}
    key = ""
    for line in text.splitlines():
        if line and not line[0].isspace() and ":" in line:
            key = line.split(":", 1)[0]
            out[key] = []
        out.setdefault(key, []).append(line)
    return {k: "\n".join(v) + "\n" for k, v in out.items() if k}


@dataclass
class Base:
    name: str
    path: Path
    full_text: str
    text: str
    data: dict[str, Any]
    sections: dict[str, str]


def _base(name: str, path: Path) -> Base:
    full = path.read_text(encoding="utf-8")
    text = _strip_comments(full)
    data = yaml.safe_load(text)
    assert data == yaml.safe_load(full)
    return Base(name, path, full, text, data, _sections(text))


BASE = {name: _base(name, path) for name, path in BASES.items()}


def _copy(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_copy(v) for v in value]
    return value


def _hostile_value(rng: random.Random) -> Any:
    roll = rng.randrange(16)
    if roll < 4:
        return hostile_float(rng)
    if roll == 4:
        return rng.choice((10**400, -(10**400), 2**63, -(2**63) - 1, 0, -1, 1, 2**31))
    if roll == 5:
        return rng.choice((True, False, None))
    if roll == 6:
        return rng.choice(("", "x" * 5000, "a\nb", "\x00", "now", "auto", "-1", "1e999",
                           "udpin://0.0.0.0:0", "serial:///dev/null:0", "tcp://[::1]:99999"))
    if roll == 7:
        return rng.choice((datetime.date(2026, 2, 28), datetime.datetime(2026, 12, 12, 13),
                           b"\x00\xff"))
    if roll == 8:
        deep: Any = 1.0
        for _ in range(rng.choice((3, 50, 500))):
            deep = [deep]
        return deep
    if roll == 9:
        loop: list[Any] = []
        loop.append(loop)
        return loop
    if roll == 10:
        return [rng.uniform(-1e3, 1e3) for _ in range(rng.choice((0, 1, 3, 200)))]
    if roll == 11:
        return {rng.choice(("x", "", "a\nb", 1, None, 2.5)): 1}
    if roll == 12:
        return rng.uniform(-1e7, 1e7)
    if roll == 13:
        return rng.choice((0.0, -0.0, 1e-9, 1e9, 500.0, 501.0, 100.0, 254, 255))
    if roll == 14:
        return [hostile_float(rng), hostile_float(rng)]
    return rng.randint(-10, 1000)


def _mutate_data(rng: random.Random, value: Any, p: float, depth: int = 0) -> Any:
    if isinstance(value, dict):
        out: dict[Any, Any] = {}
        for k, v in value.items():
            roll = rng.random()
            if roll < p / 3:
                continue                                            # drop the key
            if roll < p:
                out[k] = _hostile_value(rng)
            else:
                out[k] = _mutate_data(rng, v, p, depth + 1)
        if rng.random() < p / 3:
            out[rng.choice(("extra", "Name", "vehicles ", "", "v", 7, None))] = 1  # unknown key
        return out
    if isinstance(value, list) and depth < 8:
        items = [_hostile_value(rng) if rng.random() < p else _mutate_data(rng, v, p, depth + 1)
                 for v in value]
        if items and rng.random() < p / 2:
            items.append(items[rng.randrange(len(items))])          # a duplicate entry
        return items
    return value


@dataclass
class ConfigCase:
    base: str
    mode: str
    """``data``, ``section`` or ``text``."""
    data: Any = None
    text: str = ""
    section: str = ""

    def to_bytes(self) -> bytes:
        if self.mode == "data":
            try:
                return yaml.safe_dump(self.data, allow_unicode=True).encode("utf-8", "replace")
            except (yaml.YAMLError, RecursionError, ValueError):
                return repr(self.data)[:100_000].encode()
        if self.mode == "section":
            rest = "".join(t for k, t in BASE[self.base].sections.items() if k != self.section)
            return (rest + self.text).encode("utf-8", "replace")
        return self.text.encode("utf-8", "replace")


def generate(rng: random.Random) -> ConfigCase:
    base = rng.choices(("companion", "paper", "mixed"), (3, 2, 1))[0]
    b = BASE[base]
    roll = rng.random()
    if roll < DATA_SHARE:
        p = rng.choice((0.02, 0.05, 0.1, 0.3))
        return ConfigCase(base, "data", data=_mutate_data(rng, _copy(b.data), p))
    if roll < DATA_SHARE + SECTION_SHARE:
        key = rng.choice(list(b.sections))
        return ConfigCase(base, "section", section=key,
                          text=mutate_text(rng, b.sections[key], _tokens(rng)))
    source = b.full_text if rng.random() < 0.1 else b.text
    return ConfigCase(base, "text", text=mutate_text(rng, source, _tokens(rng)))


def _tokens(rng: random.Random) -> tuple[str, ...]:
    return DEEP_TOKENS if rng.random() < 0.01 else YAML_TOKENS


# -- checks ------------------------------------------------------------------------------------

def _non_finite(value: Any, path: str = "", depth: int = 0) -> str | None:
    """The path of a non-finite float inside a config model or a scenario, else None."""
    if depth > 20:
        return None
    if isinstance(value, float):
        return None if math.isfinite(value) else path or "(value)"
    if isinstance(value, BaseModel):
        return _non_finite(value.model_dump(), path, depth + 1)
    if is_dataclass(value) and not isinstance(value, type):
        for f in fields(value):
            if f.name in ("phase_spacing_rad",):
                continue
            found = _non_finite(getattr(value, f.name), f"{path}.{f.name}", depth + 1)
            if found:
                return found
        return None
    if isinstance(value, dict):
        for k, v in value.items():
            found = _non_finite(v, f"{path}.{k}", depth + 1)
            if found:
                return found
    if isinstance(value, list | tuple):
        for i, v in enumerate(value):
            found = _non_finite(v, f"{path}[{i}]", depth + 1)
            if found:
                return found
    return None


def check_config_error(exc: ConfigError, source: str) -> str:
    """Every line names the file, then one problem (a key path or a YAML position)."""
    text = str(exc)
    assert exc.problems, "a ConfigError without a problem"
    lines = text.split("\n")
    assert len(lines) == len(exc.problems), (lines, exc.problems)
    for line, problem in zip(lines, exc.problems, strict=True):
        assert line == f"{source}: {problem}", (line, problem)
        assert problem.strip() and "\r" not in problem and "\u2028" not in problem, problem
        assert len(line) <= 600, line[:600]
        assert "Traceback" not in line
    return "config-error"


class ConfigHarness:
    """Writes inputs to a temporary folder and runs the real loaders on them."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.valid = 0
        self.services = 0

    def _accept_companion(self, cfg: CompanionConfig, source: str) -> str:
        bad = _non_finite(cfg)
        assert bad is None, f"{source}: a non-finite number was accepted at {bad}"
        FleetService(cfg, dry_run=True, log_dir=None, source=source)
        self.services += 1
        return "valid"

    def _load(self, base: str, path: Path) -> str:
        if base == "companion":
            return self._accept_companion(_load_config(path), str(path))
        scn = load_scenario(path)
        bad = _non_finite(scn)
        assert bad is None, f"{path}: a non-finite number was accepted at {bad}"
        return "valid"

    def _validate(self, base: str, data: Any, source: str) -> str:
        if not isinstance(data, dict):
            return "not-a-mapping"
        if base == "companion":
            return self._accept_companion(validate(CompanionConfig, data, source), source)
        scn = scenario_from_mapping(data, source)
        bad = _non_finite(scn)
        assert bad is None, f"{source}: a non-finite number was accepted at {bad}"
        return "valid"

    def check(self, case: ConfigCase) -> str:
        path = self.folder / f"{case.base}.yaml"
        try:
            if case.mode == "data":
                outcome = self._validate(case.base, case.data, str(path))
            elif case.mode == "section":
                path.write_text(case.text, encoding="utf-8", errors="surrogateescape")
                section = load_yaml_mapping(path)
                data = {**BASE[case.base].data, **section}
                outcome = self._validate(case.base, data, str(path))
            else:
                path.write_bytes(case.text.encode("utf-8", "surrogateescape"))
                outcome = self._load(case.base, path)
        except ConfigError as exc:
            return f"{case.mode}:{check_config_error(exc, str(path))}"
        if outcome == "valid":
            self.valid += 1
        return f"{case.mode}:{outcome}"


def _fuzz(count: int) -> None:
    with tempfile.TemporaryDirectory(prefix="fuzz-config-", dir=_TMP) as tmp:
        harness = ConfigHarness(Path(tmp))
        report = run_fuzz("config", count, fuzz_seed(), generate, harness.check,
                          ConfigCase.to_bytes, ".yaml")
    assert report.inputs == count
    # Both outcomes must be common: a fuzzer that only breaks the YAML tests little.
    assert harness.valid > count // 20, report.outcomes
    assert sum(v for k, v in report.outcomes.items() if k.endswith("config-error")) > count // 4
    for mode in ("data", "section", "text"):
        assert any(k.startswith(mode) for k in report.outcomes), report.outcomes


def test_fuzz_config_loaders() -> None:
    """Default tier: 100 000 configs (FUZZ_INPUTS overrides): a valid config or ConfigError."""
    _fuzz(input_count(DEFAULT_INPUTS))


@pytest.mark.slow
def test_fuzz_config_loaders_slow() -> None:
    _fuzz(input_count(SLOW_INPUTS))


# -- the regression corpus ---------------------------------------------------------------------

CORPUS = corpus_files("config")


def _corpus_loader(path: Path) -> Callable[[Path], object]:
    return _load_config if path.name.startswith("companion") else load_scenario


@pytest.mark.parametrize("path", CORPUS, ids=[p.stem for p in CORPUS])
def test_config_corpus(path: Path, tmp_path: Path) -> None:
    """Each kept file (``companion--*`` a companion config, ``scenario--*`` a scenario): the
    real loader gives a config with finite numbers or a ConfigError naming the file."""
    target = tmp_path / path.name
    target.write_bytes(path.read_bytes())
    harness = ConfigHarness(tmp_path)
    try:
        loaded = _corpus_loader(path)(target)
    except ConfigError as exc:
        check_config_error(exc, str(target))
        return
    if isinstance(loaded, CompanionConfig):
        harness._accept_companion(loaded, str(target))
    else:
        assert _non_finite(loaded) is None


HOSTILE_CLI_FILES = {
    "nan-altitude": BASE["companion"].text.replace("altitude_m: 100", "altitude_m: .nan"),
    "bad-date": "mission: {epoch: 2026-02-30}\n" + BASE["companion"].text,
    "deep": "vehicles: " + "[" * 5000 + "]" * 5000 + "\n",
    "not-utf8": "name: \udcff\n",
    "bomb": "bomb: [" + ", ".join(["&a0 [x, x, x, x, x, x, x, x, x]"] + [
        f"&a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 9)]) + "]\n"
    + BASE["companion"].text,
}


@pytest.mark.process
@pytest.mark.parametrize("name", sorted(HOSTILE_CLI_FILES))
@pytest.mark.parametrize("command", ["check-config", "run"])
def test_cli_refuses_hostile_config_in_one_line(name: str, command: str,
                                                 tmp_path: Path) -> None:
    """``companion check-config FILE`` / ``companion run --config FILE`` on a hostile file:
    exit 2, one stderr line with the command's prefix naming the file, no traceback."""
    path = tmp_path / f"{name}.yaml"
    path.write_bytes(HOSTILE_CLI_FILES[name].encode("utf-8", "surrogateescape"))
    args = [command, str(path)] if command == "check-config" else [command, "--config",
                                                                     str(path)]
    proc = subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True,
                          text=True, timeout=60, check=False)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert len(lines) == 1, proc.stderr[-2000:]
    assert lines[0].startswith(f"companion {command}: {path}: "), lines[0]
    assert "Traceback" not in proc.stderr
