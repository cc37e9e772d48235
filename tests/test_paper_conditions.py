"""Issue 17: the default preset is the new law, and ``sim scenario`` warns when a scenario flown
with the ``paper`` preset leaves the paper's conditions (wind, other obstacle or target speeds,
other speed limits): that law is reproduced as published and has no margin there."""

from __future__ import annotations

import subprocess
import sys

import pytest

from companion.config import validate
from companion.config.companion import CompanionConfig
from companion.config.guidance import GuidanceConfig
from companion.guidance.params import DEFAULT_PRESET, PHASE_PI, PRESETS
from sim.world.paper_conditions import paper_differences, paper_preset_warning
from sim.world.scenario import scenario_from_mapping
from tests.scenarios import PAPER_YAML, ROOT, paper_mapping


def test_a_config_naming_no_preset_flies_phase_pi() -> None:
    assert DEFAULT_PRESET == "phase-pi" and PRESETS[DEFAULT_PRESET] == PHASE_PI
    assert GuidanceConfig().to_params() == PHASE_PI
    scn = scenario_from_mapping({k: v for k, v in paper_mapping().items() if k != "guidance"})
    assert scn.guidance_preset == "phase-pi" and scn.guidance == PHASE_PI
    cfg = validate(CompanionConfig, {"vehicles": [{"name": "uav1", "sysid": 1,
                                                   "link": "udpin://127.0.0.1:1"}],
                                     "target": {"start_m": [0, 0], "velocity_m_s": [0, 0]}},
                   "<test>")
    assert cfg.guidance.to_params() == PHASE_PI


def test_the_paper_scenario_is_within_the_paper_conditions() -> None:
    scn = scenario_from_mapping(paper_mapping())
    assert scn.guidance_preset == "paper"
    assert paper_differences(scn) == []
    assert paper_preset_warning(scn, "sim scenario") is None


def test_each_difference_is_named() -> None:
    mapping = paper_mapping()
    mapping["wind_m_s"] = [-4.243, 4.243]
    mapping["target"]["velocity_m_s"] = [0, 12]
    mapping["obstacles"][4]["velocity_m_s"] = [0, 15]
    mapping["guidance"]["field_speed_m_s"] = 18
    mapping["vehicles"][1]["limits"] = {"turn_rate_max_rad_s": 0.15}
    found = paper_differences(scenario_from_mapping(mapping))
    assert found == ["wind 6 m/s (the paper's: none)", "target speed 12 m/s (the paper's: 10)",
                     "obstacle 'mover' at 15 m/s (the paper's: at most 5)",
                     "guidance field_speed_m_s 18 (the paper's: 20)",
                     "uav2 limits turn_rate_max_rad_s 0.15 (the paper's: 0.2)"]
    mapping["guidance"]["preset"] = "phase-pi"  # the new law: nothing to warn about
    assert paper_preset_warning(scenario_from_mapping(mapping), "sim scenario") is None


@pytest.mark.process
def test_sim_scenario_warns_on_stderr_and_still_runs() -> None:
    def check(*extra: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "sim.cli", "scenario", str(PAPER_YAML),
                               "--check", *extra], cwd=ROOT, capture_output=True, text=True,
                              timeout=60, check=False)

    quiet = check()
    assert quiet.returncode == 0 and quiet.stderr == ""
    windy = check("--set", "wind_m_s=[-4.243,4.243]")
    assert windy.returncode == 0 and "ok (3 vehicles" in windy.stdout
    assert windy.stderr.splitlines() == [
        f"sim scenario: warning: {PAPER_YAML}: the paper preset outside the paper's "
        "conditions: wind 6 m/s (the paper's: none); its law has no margin there "
        "(docs/guidance.md 10); phase-pi, the default preset, is made for them"]
