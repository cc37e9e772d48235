"""The companion's config: schema errors name every bad key; link URLs; check-config."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from companion.config import ConfigError, load_yaml_mapping, validate
from companion.config.companion import CompanionConfig
from companion.mavlink.url import parse_link_url
from tests.scenarios import ROOT

EXAMPLE = ROOT / "configs" / "companion-example.yaml"


def test_example_config_is_valid_and_documents_the_defaults() -> None:
    cfg = validate(CompanionConfig, load_yaml_mapping(EXAMPLE), str(EXAMPLE))
    assert cfg.vehicles[0].link_url.scheme == "serial"
    assert cfg.vehicles[0].link_url.baud == 921600
    assert cfg.guidance.to_params().heading_gain_1_s == 1.0
    assert cfg.watchdogs.telemetry_timeout_s == 0.5 and cfg.rates.guidance_hz == 20


@pytest.mark.parametrize(("url", "expected"), [
    ("udpin://127.0.0.1:14540", ("udpin", "127.0.0.1", 14540)),
    ("udpout://10.0.0.2:14580", ("udpout", "10.0.0.2", 14580)),
    ("tcp://localhost:5760", ("tcp", "localhost", 5760)),
])
def test_network_link_urls(url: str, expected: tuple[str, str, int]) -> None:
    u = parse_link_url(url)
    assert (u.scheme, u.host, u.port) == expected
    assert str(u) == url


@pytest.mark.parametrize("bad", ["udp://:14540", "udpin://:14540", "udpout://0.0.0.0:1",
                                 "tcp://host:99999", "serial://", "carrier-pigeon://x:1"])
def test_bad_link_urls_are_refused(bad: str) -> None:
    with pytest.raises(ValueError):
        parse_link_url(bad)


def _check(tmp_path: Path, data: dict) -> subprocess.CompletedProcess[str]:  # type: ignore[type-arg]
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(data))
    return subprocess.run([sys.executable, "-m", "companion.cli", "check-config", str(path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=60, check=False)


@pytest.mark.process
def test_check_config_names_every_bad_key(tmp_path: Path) -> None:
    data = load_yaml_mapping(EXAMPLE)
    assert _check(tmp_path, data).returncode == 0
    data["vehicles"][1]["sysid"] = 300
    data["vehicles"][0]["link"] = "udp://x"
    data["watchdogs"]["telemetry_timeout_s"] = -1
    data["rates"]["guidance_hz"] = "fast"
    data["offboard"]["resume"] = "sometimes"
    data["colour"] = "red"
    proc = _check(tmp_path, data)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    keys = [line.split(": ")[2] for line in lines]
    assert keys == ["vehicles[0].link", "vehicles[1].sysid", "rates.guidance_hz",
                    "watchdogs.telemetry_timeout_s", "offboard.resume", "colour"], lines
    # every line keeps the command's prefix, then names the file
    assert all(line.startswith(f"companion check-config: {tmp_path / 'c.yaml'}: ")
               for line in lines)


def test_duplicate_vehicles_are_refused() -> None:
    data = load_yaml_mapping(EXAMPLE)
    data["vehicles"][1]["sysid"] = 1
    with pytest.raises(ConfigError, match="sysids must be unique, repeated: 1"):
        validate(CompanionConfig, data, "c.yaml")


@pytest.mark.parametrize("name", ["../../tmp/evil", "uav/1", "uav\n1", "uav\x001", ".hidden",
                                  "x" * 33, ""])
def test_vehicle_names_that_are_not_plain_file_names_are_refused(name: str) -> None:
    """The name becomes LOGDIR/<name>.tlog and a STATUSTEXT: no path parts, no control
    characters (found reviewing the config fuzzer's accepted inputs)."""
    data = load_yaml_mapping(EXAMPLE)
    data["vehicles"][0]["name"] = name
    with pytest.raises(ConfigError, match=r"vehicles\[0\]\.name"):
        validate(CompanionConfig, data, "c.yaml")
