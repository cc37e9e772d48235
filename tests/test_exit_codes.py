"""companion.exit_codes: the CLIs' exit statuses keep their historical values."""

from __future__ import annotations

from companion.exit_codes import ExitCode


def test_the_values_are_the_ones_the_clis_always_returned() -> None:
    assert {c.name: int(c) for c in ExitCode} == {
        "OK": 0, "FAILED": 1, "USAGE": 2, "LINK": 3, "UNREACHABLE": 4, "PREFLIGHT": 5,
        "RUNNING": 6, "INTERRUPTED": 130}


def test_an_exit_code_prints_as_its_number() -> None:
    assert f"{ExitCode.USAGE}" == "2" and str(ExitCode.INTERRUPTED) == "130"
