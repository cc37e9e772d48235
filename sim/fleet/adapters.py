"""Each vehicle flies one companion setpoint adapter (companion config ``vehicles[i].adapter``),
and its stub gets the matching autopilot personality (``ADAPTER_STUBS``). Which adapter: the
launcher's per-vehicle choice, else the scenario vehicle's ``adapter`` key, else the launcher's
default, else px4-multicopter (``vehicle_adapters``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from sim.fleet.errors import LaunchError
from sim.world.scenario import Scenario


@dataclass(frozen=True)
class StubPersonality:
    """The stub's ``--autopilot`` and ``--airframe`` for one setpoint adapter."""

    autopilot: str
    airframe: str


DEFAULT_ADAPTER = "px4-multicopter"
ADAPTER_STUBS: dict[str, StubPersonality] = {
    # PX4 velocity + yaw rate: the paper's unicycle by default (``--airframe multicopter``
    # for the stub's multicopter model)
    "px4-multicopter": StubPersonality("px4", "unicycle"),
    "px4-fw-course": StubPersonality("px4", "fixed-wing"),    # Guided Course commands
    "px4-fw-offboard": StubPersonality("px4", "fixed-wing"),  # position-only offboard
    "ardupilot-copter": StubPersonality("ardupilot", "multicopter"),  # GUIDED velocity
    "ardupilot-plane": StubPersonality("ardupilot", "fixed-wing"),    # GUIDED_CHANGE_*
}
"""Setpoint adapter -> the stub personality it is flown against (keys: ``AdapterName``)."""
PX4_MULTICOPTER_AIRFRAMES = ("unicycle", "multicopter")
"""Airframes the launcher may give a px4-multicopter vehicle's stub."""


def check_adapter(name: str, what: str) -> str:
    if name not in ADAPTER_STUBS:
        raise LaunchError(f"{what}: unknown adapter {name!r} "
                          f"(known: {', '.join(ADAPTER_STUBS)})")
    return name


def vehicle_adapters(scn: Scenario, default: str | None = None,
                     per_vehicle: Mapping[str, str] | None = None) -> list[str]:
    """Every vehicle's adapter: ``per_vehicle[name]``, else the scenario vehicle's ``adapter``
    key, else ``default``, else px4-multicopter. Unknown names (adapters, vehicles) are
    LaunchErrors."""
    per_vehicle = dict(per_vehicle or {})
    names = [v.name for v in scn.vehicles]
    for n, a in per_vehicle.items():
        if n not in names:
            raise LaunchError(f"--adapter {n}={a}: no vehicle {n!r} in the scenario "
                              f"(vehicles: {', '.join(names)})")
        check_adapter(a, f"--adapter {n}={a}")
    if default is not None:
        check_adapter(default, f"--adapter {default}")
    return [per_vehicle.get(v.name) or v.adapter or default or DEFAULT_ADAPTER
            for v in scn.vehicles]
