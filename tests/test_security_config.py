"""Security settings mean what they say (issue 13): the broker URL's scheme decides TLS,
plain text leaves the machine only when the config says ``insecure``, credentials never sit
in a URL, and a MAVSDK link is never configured with signing it would not do."""

from __future__ import annotations

from typing import Any

import pytest

from companion.config import ConfigError, validate
from companion.config.companion import BusConfig, CompanionConfig, VehicleLinkConfig

SECRET = "hunter2-s3cret"


def _bus(**kw: Any) -> BusConfig:
    return BusConfig.model_validate({"fleet": "alpha", "username": "uav1", **kw})


def _companion(bus: dict[str, Any]) -> dict[str, Any]:
    return {"vehicles": [{"name": "uav1", "link": "udpin://127.0.0.1:14540", "sysid": 1}],
            "target": {"start_m": [0, 0], "velocity_m_s": [0, 1]},
            "bus": {"fleet": "alpha", "username": "uav1", **bus}}


@pytest.mark.parametrize("url", ["mqtt://127.0.0.1:1883", "mqtt://localhost:1883",
                                 "mqtt://[::1]:1883", "mqtt://127.0.0.2:1883"])
def test_plain_mqtt_to_loopback_is_accepted(url: str) -> None:
    assert not _bus(url=url).tls


@pytest.mark.parametrize("url", ["mqtt://10.0.0.1:1883", "mqtt://broker.example:1883",
                                 "mqtt://0.0.0.0:1883"])
def test_plain_mqtt_to_another_host_needs_insecure(url: str) -> None:
    with pytest.raises(ConfigError) as err:
        validate(CompanionConfig, _companion({"url": url}), "c.yaml")
    [problem] = err.value.problems
    assert problem.startswith("bus: ") and "bus.insecure: true" in problem
    assert "mqtts://" in problem
    assert not _bus(url=url, insecure=True).tls


def test_mqtts_is_tls_with_or_without_a_ca_file() -> None:
    assert _bus(url="mqtts://10.0.0.1:8883").tls
    assert _bus(url="mqtts://10.0.0.1:8883", ca_file="/etc/ca.pem").tls


def test_a_ca_file_with_plain_mqtt_is_refused() -> None:
    with pytest.raises(ConfigError) as err:
        validate(CompanionConfig, _companion({"url": "mqtt://127.0.0.1:1883",
                                              "ca_file": "/etc/ca.pem"}), "c.yaml")
    assert err.value.problems == ["bus: bus.ca_file needs an mqtts:// url (mqtt:// is plain "
                                  "text)"]


@pytest.mark.parametrize("url", [f"mqtts://uav1:{SECRET}@10.0.0.1:8883",
                                 f"mqtt://uav1:{SECRET}@127.0.0.1:1883",
                                 f"mqtts://{SECRET}@10.0.0.1:8883",
                                 f"mqtts://uav1:{SECRET}@10.0.0.1:bad"])
def test_credentials_in_the_url_are_refused_without_echoing_them(url: str) -> None:
    with pytest.raises(ConfigError) as err:
        validate(CompanionConfig, _companion({"url": url}), "c.yaml")
    [problem] = err.value.problems
    assert "credentials in the URL are refused" in problem
    assert "bus.password_file" in problem
    assert SECRET not in str(err.value)


@pytest.mark.parametrize("url", [f"mqtts://10.0.0.1:8883/?password={SECRET}",
                                 f"mqtts://10.0.0.1:8883/{SECRET}",
                                 f"mqtt://127.0.0.1:1883#{SECRET}"])
def test_a_malformed_url_is_refused_without_echoing_its_query(url: str) -> None:
    """Review finding: any other malformed URL was echoed whole (a ?password= with it)."""
    with pytest.raises(ConfigError) as err:
        validate(CompanionConfig, _companion({"url": url}), "c.yaml")
    [problem] = err.value.problems
    assert "not shown" in problem and SECRET not in str(err.value)


def test_insecure_with_mqtts_is_refused_not_ignored() -> None:
    with pytest.raises(ConfigError) as err:
        validate(CompanionConfig, _companion({"url": "mqtts://10.0.0.1:8883",
                                              "insecure": True}), "c.yaml")
    [problem] = err.value.problems
    assert "bus.insecure applies to mqtt:// only" in problem


@pytest.mark.process
@pytest.mark.parametrize("tool", ["target", "operator"])
def test_the_sim_bus_tools_refuse_plain_text_to_another_host(tool: str, tmp_path: Any) -> None:
    """Review finding: `sim target` (and the new `sim operator`) sent the password in clear to
    any host over mqtt://, with no switch; now the companion's rule, with --insecure."""
    import subprocess  # noqa: PLC0415
    import sys  # noqa: PLC0415

    from tests.scenarios import ROOT  # noqa: PLC0415

    pw = tmp_path / "pw"
    pw.write_text(SECRET + "\n", encoding="utf-8")
    key = tmp_path / "key"
    key.write_text("ab" * 32 + "\n", encoding="utf-8")
    key.chmod(0o600)
    common = ["--broker", "mqtt://10.255.255.1:1883", "--password-file", str(pw),
              "--connect-timeout", "0.5"]
    argv = (["target", str(ROOT / "configs" / "paper.yaml"), *common] if tool == "target"
            else ["operator", "cmd", "hold", "--to", "fleet", *common, "--key-file", str(key),
                  "--epoch", "now"])
    proc = subprocess.run([sys.executable, "-m", "sim.cli", *argv], cwd=ROOT,
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2, proc.stderr
    assert "plain text to a non-loopback host" in proc.stderr and SECRET not in proc.stderr


def test_the_config_dump_holds_paths_never_secrets() -> None:
    cfg = validate(CompanionConfig, _companion({"url": "mqtts://10.0.0.1:8883",
                                                "password_file": "/etc/uav/bus.pw"}), "c")
    dumped = cfg.model_dump_json()
    assert "/etc/uav/bus.pw" in dumped and "password\"" not in dumped


@pytest.mark.parametrize("require", [True, False])
def test_mavsdk_with_signing_is_refused(require: bool) -> None:
    data = {"name": "uav1", "link": "udpin://127.0.0.1:14540", "sysid": 1, "driver": "mavsdk",
            "signing": {"key_file": "/etc/uav/uav1.key", "require": require}}
    with pytest.raises(ValueError, match="signing is not supported with driver mavsdk"):
        VehicleLinkConfig.model_validate(data)
    data.pop("signing")
    assert VehicleLinkConfig.model_validate(data).driver == "mavsdk"
    data["driver"] = "pymavlink"
    data["signing"] = {"key_file": "/etc/uav/uav1.key"}
    assert VehicleLinkConfig.model_validate(data).signing is not None
