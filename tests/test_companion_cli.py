"""`companion params`: the resolved guidance parameters, and clear errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.scenarios import PAPER_YAML, ROOT

pytestmark = pytest.mark.process


def _companion(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=60, check=False)


def _value(stdout: str, name: str) -> str:
    line = next(line for line in stdout.splitlines() if line.startswith(name + " "))
    return line.split()[1]


def test_presets_and_config_overrides() -> None:
    default = _companion("params")  # phase-pi
    assert default.returncode == 0
    assert _value(default.stdout, "phase_controller") == "pi"
    assert _value(default.stdout, "heading_gain_1_s") == "1.0"
    paper = _companion("params", "--preset", "paper")
    assert _value(paper.stdout, "heading_gain_1_s") == "20.0"
    assert _value(paper.stdout, "source_strength_m_s") == "20.4"
    assert _value(paper.stdout, "phase_controller") == "p"
    fast = _companion("params", "--preset", "companion-20hz")
    assert _value(fast.stdout, "heading_gain_1_s") == "1.0"
    cfg = _companion("params", "--config", str(PAPER_YAML))
    assert _value(cfg.stdout, "vortex_gain") == "0.3"  # the override in configs/paper.yaml


def test_bad_guidance_section_is_one_line_and_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("guidance:\n  preset: paper\n  standoff_radius_m: -5\n")
    proc = _companion("params", "--config", str(bad))
    assert proc.returncode == 2
    assert proc.stderr.strip() == (f"companion params: {bad}: guidance: standoff_radius_m: "
                                   "Input should be greater than 0")
