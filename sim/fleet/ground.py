"""The ground operator of a ground-start run (``sim fleet --ground-start``, ``planned_run(...,
ground_start=True)``): the stubs start on the ground, disarmed; over their GCS links the
launcher does what a pilot with a ground station would, and only then starts the companion.

Per vehicle, as the firmware wants it (docs/autopilots.md, "Vehicles on the ground"):

- PX4 (multicopter, fixed-wing, the paper's unicycle): arm, MAV_CMD_NAV_TAKEOFF with param7 the
  AMSL altitude (home + the vehicle's altitude); AUTO_TAKEOFF ends in Hold (AUTO_LOITER).
- ArduCopter: GUIDED, arm, NAV_TAKEOFF (param7: altitude above home), then LOITER, so that the
  companion's GUIDED is a mode change of its own, not a takeover of the operator's GUIDED.
- ArduPlane: arm, TAKEOFF mode (13) with TKOFF_ALT the vehicle's altitude (set at start); it
  climbs out along its heading and loiters.

A vehicle is airborne when its EXTENDED_SYS_STATE says IN_AIR, it is within ALTITUDE_TOL_M of
its altitude and in its hold mode. The run's epoch is chosen (``ground_start_lead_s``) so
that mission time 0 falls after the last takeoff and the companion's engagement; the
companion is started ENGAGE_LEAD_WALL_S before mission time 0.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from companion import clock, lockstep
from companion.exit_codes import ExitCode
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.enums import MavCmd, MavLandedState, MavModeFlag, MavResult
from companion.mavlink.px4_modes import HOLD
from companion.mavlink.udp import Address, UdpLink


class TakeoffPlan(Protocol):
    """What the operator needs of a vehicle (sim.fleet.plans.StubPlan has it)."""

    @property
    def vehicle(self) -> str: ...
    @property
    def sysid(self) -> int: ...
    @property
    def autopilot(self) -> str: ...
    @property
    def airframe(self) -> str: ...
    @property
    def params(self) -> tuple[tuple[str, float], ...]: ...


@dataclass(frozen=True)
class GroundVehicle:
    """A TakeoffPlan on its own (the lockstep operator process reads these from its spec)."""

    vehicle: str
    sysid: int
    autopilot: str
    airframe: str
    params: tuple[tuple[str, float], ...]

GROUND_SYSID = 255
"""The ground station's sysid (QGroundControl's, and ArduPilot's MAV_GCS_SYSID default)."""
GROUND_COMPID = 190  # MAV_COMP_ID_MISSIONPLANNER
ALTITUDE_TOL_M = 2.0
GCS_STREAM_HZ = 4.0
"""The rate the operator asks for position and landed state (mission Hz)."""
COMMAND_TIMEOUT_S = 1.0
"""Mission seconds an ACK may take before the command is sent again (5 tries)."""
COMMAND_TRIES = 5
PX4_MC_TAKEOFF_M_S = 1.5
"""PX4 MPC_TKO_SPEED's default: the multicopter's takeoff climb rate."""
TAKEOFF_SLACK = 1.3
"""Estimated takeoff time over altitude / climb rate (the last metres are slower)."""
TAKEOFF_FIXED_S = 15.0
"""Mission seconds of a takeoff besides the climb: arming, mode changes, the acknowledgements."""
STUB_START_WALL_S = 3.0
"""Wall seconds for the stub processes to come up (start-up of the interpreter)."""
ENGAGE_LEAD_WALL_S = 5.0
"""Wall seconds before mission time 0 at which the launcher starts the companion (the
vehicles hold meanwhile): its start-up, parameter reads, the pre-stream and the mode change
take 2-4 s on a loaded 2-core machine. Sooner would have the guidance circle the target
before it starts to move; later, engage the fleet after mission time 0."""
ARDUCOPTER_GUIDED, ARDUCOPTER_LOITER = 4, 5
ARDUPLANE_TAKEOFF, ARDUPLANE_LOITER = 13, 12


def takeoff_climb_m_s(plan: TakeoffPlan) -> float:
    """The climb rate of the vehicle's takeoff, from its start parameters."""
    params = dict(plan.params)
    if plan.autopilot == "px4":
        if plan.airframe == "multicopter":
            return params.get("MPC_TKO_SPEED", PX4_MC_TAKEOFF_M_S)
        return params.get("FW_T_CLMB_MAX", 5.0)
    if plan.airframe == "multicopter":
        return params.get("WPNAV_SPEED_UP", 250.0) * 0.01  # cm/s
    return params.get("TECS_CLMB_MAX", 5.0)


def takeoff_estimate_s(plan: TakeoffPlan, altitude_m: float) -> float:
    """Mission seconds from the first command to airborne at ``altitude_m``."""
    return TAKEOFF_SLACK * altitude_m / max(takeoff_climb_m_s(plan), 0.1) + TAKEOFF_FIXED_S


def ground_start_lead_s(plans: Sequence[TakeoffPlan], altitudes: Mapping[str, float],
                        time_scale: float) -> float:
    """Wall seconds from now to the run's epoch (mission time 0, when the target starts): the
    stubs' start-up, the slowest takeoff and the companion's engagement."""
    slowest = max(takeoff_estimate_s(p, altitudes[p.vehicle]) for p in plans)
    return STUB_START_WALL_S + slowest / time_scale + ENGAGE_LEAD_WALL_S


@dataclass
class _Vehicle:
    heartbeat: MAVLinkMessage | None = None
    position: MAVLinkMessage | None = None
    landed_state: int | None = None

    @property
    def relative_alt_m(self) -> float:
        return -math.inf if self.position is None else self.position.relative_alt * 1e-3

    @property
    def home_amsl_m(self) -> float:
        assert self.position is not None
        return float(self.position.alt - self.position.relative_alt) * 1e-3

    @property
    def mode(self) -> int | None:
        return None if self.heartbeat is None else int(self.heartbeat.custom_mode)


class GroundOperator:
    """One ground station on the stubs' shared GCS port (every stub sends there)."""

    def __init__(self, mission_time_s: Callable[[], float], time_scale: float) -> None:
        self.mission_time_s = mission_time_s
        self.time_scale = time_scale
        self.vehicles: dict[int, _Vehicle] = {}
        self._acks: dict[tuple[int, int], asyncio.Future[int]] = {}
        self._peers: dict[int, Address] = {}
        self.link: UdpLink | None = None

    async def open(self, port: int) -> None:
        self.link = await UdpLink.open(MavlinkCodec(GROUND_SYSID, GROUND_COMPID),
                                       ("127.0.0.1", port), self._on_message, max_peers=256,
                                       name="ground")

    def close(self) -> None:
        if self.link is not None:
            self.link.close()

    def _on_message(self, msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        if msg.get_srcComponent() != 1:
            return
        sysid = int(msg.get_srcSystem())
        self._peers[sysid] = addr
        v = self.vehicles.setdefault(sysid, _Vehicle())
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            v.heartbeat = msg
        elif kind == "GLOBAL_POSITION_INT":
            v.position = msg
        elif kind == "EXTENDED_SYS_STATE":
            v.landed_state = int(msg.landed_state)
        elif kind == "COMMAND_ACK":
            fut = self._acks.get((sysid, int(msg.command)))
            if fut is not None and not fut.done():
                fut.set_result(int(msg.result))

    async def wait_until(self, what: str, pred: Callable[[], bool], timeout_s: float) -> None:
        """Poll ``pred`` until true; TimeoutError after ``timeout_s`` mission seconds."""
        deadline = self.mission_time_s() + timeout_s
        while not pred():
            if self.mission_time_s() > deadline:
                raise TimeoutError(f"ground start: {what} not within {timeout_s:g} mission s")
            await asyncio.sleep(0.02)

    async def command(self, sysid: int, command: int, *params: float) -> None:
        """COMMAND_LONG to one vehicle until ACCEPTED (RuntimeError on a refusal)."""
        assert self.link is not None
        p = [*params, *[0.0] * (7 - len(params))]
        loop = asyncio.get_running_loop()
        for _ in range(COMMAND_TRIES):
            fut: asyncio.Future[int] = loop.create_future()
            self._acks[(sysid, command)] = fut
            self.link.send_to(self.link.codec.encoder.command_long_encode(
                sysid, 1, command, 0, *p), self._peers[sysid])
            try:
                result = await asyncio.wait_for(fut, COMMAND_TIMEOUT_S / self.time_scale)
            except TimeoutError:
                continue
            if result != MavResult.ACCEPTED:
                raise RuntimeError(f"ground start: sysid {sysid} refused command {command}: "
                                   f"{MavResult(result).name}")
            return
        raise TimeoutError(f"ground start: sysid {sysid}: no answer to command {command}")

    async def take_off(self, plan: TakeoffPlan, altitude_m: float) -> float:
        """Arm and take off one vehicle; returns the mission time it was airborne."""
        sysid = plan.sysid
        limit_s = 3.0 * takeoff_estimate_s(plan, altitude_m)
        await self.wait_until(f"{plan.vehicle} heartbeat",
                              lambda: sysid in self.vehicles
                              and self.vehicles[sysid].heartbeat is not None, 30.0)
        # As a ground station does: ask for what it shows (ArduCopter streams nothing but
        # HEARTBEAT by default, ArduPlane 1 Hz and no EXTENDED_SYS_STATE)
        for msg_id in (mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                       mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE):
            await self.command(sysid, MavCmd.SET_MESSAGE_INTERVAL, float(msg_id),
                               1e6 / GCS_STREAM_HZ)
        await self.wait_until(f"{plan.vehicle} telemetry",
                              lambda: self.vehicles[sysid].position is not None, 30.0)
        v = self.vehicles[sysid]
        mode_cmd = MavCmd.DO_SET_MODE
        custom = float(MavModeFlag.CUSTOM_MODE_ENABLED)
        if plan.autopilot == "px4":
            hold = HOLD.custom_mode
            await self.command(sysid, MavCmd.COMPONENT_ARM_DISARM, 1.0)
            await self.command(sysid, MavCmd.NAV_TAKEOFF, 0.0, 0.0, 0.0, math.nan, math.nan,
                               math.nan, v.home_amsl_m + altitude_m)
        elif plan.airframe == "multicopter":  # ArduCopter
            hold = ARDUCOPTER_LOITER
            await self.command(sysid, mode_cmd, custom, ARDUCOPTER_GUIDED)
            await self.command(sysid, MavCmd.COMPONENT_ARM_DISARM, 1.0)
            await self.command(sysid, MavCmd.NAV_TAKEOFF, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                               altitude_m)
            await self.wait_until(f"{plan.vehicle} at {altitude_m:g} m",
                                  lambda: v.relative_alt_m >= altitude_m - ALTITUDE_TOL_M / 2,
                                  limit_s)
            await self.command(sysid, mode_cmd, custom, ARDUCOPTER_LOITER)
        else:  # ArduPlane: TKOFF_ALT was set at start
            hold = ARDUPLANE_LOITER
            await self.command(sysid, MavCmd.COMPONENT_ARM_DISARM, 1.0)
            await self.command(sysid, mode_cmd, custom, ARDUPLANE_TAKEOFF)
        await self.wait_until(
            f"{plan.vehicle} airborne at {altitude_m:g} m",
            lambda: (v.landed_state == MavLandedState.IN_AIR and v.mode == hold
                     and abs(v.relative_alt_m - altitude_m) <= ALTITUDE_TOL_M
                     and bool(v.heartbeat is not None
                              and v.heartbeat.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)),
            limit_s)
        return self.mission_time_s()


async def take_off_fleet(plans: Sequence[TakeoffPlan], altitudes: Mapping[str, float],
                         gcs_port: int, mission_time_s: Callable[[], float], time_scale: float,
                         report: Callable[[str], None] | None = None) -> dict[str, float]:
    """Arm and take off every vehicle over its GCS link (all at once, one ground station on
    ``gcs_port``); returns each vehicle's airborne mission time."""
    operator = GroundOperator(mission_time_s, time_scale)
    await operator.open(gcs_port)
    try:
        times = await asyncio.gather(*(operator.take_off(p, altitudes[p.vehicle])
                                       for p in plans))
    finally:
        operator.close()
    airborne = {p.vehicle: t for p, t in zip(plans, times, strict=True)}
    if report is not None:
        for name, t in airborne.items():
            report(f"{name}: airborne at {altitudes[name]:g} m, mission time {t:.1f} s")
    return airborne


# -- the operator as a process of a lockstep run ------------------------------------------------

def write_spec(path: Path, plans: Sequence[TakeoffPlan], altitudes: Mapping[str, float],
               gcs_port: int, epoch_utc: float, time_scale: float) -> None:
    """The spec ``python -m sim.fleet.ground`` flies (the launcher writes it)."""
    path.write_text(json.dumps({
        "gcs_port": gcs_port, "epoch_utc": epoch_utc, "time_scale": time_scale,
        "vehicles": [{"vehicle": p.vehicle, "sysid": p.sysid, "autopilot": p.autopilot,
                      "airframe": p.airframe, "params": [list(kv) for kv in p.params],
                      "altitude_m": altitudes[p.vehicle]} for p in plans]}), encoding="utf-8")


async def _fly_spec(spec: dict[str, object], out: Path) -> int:
    vehicles = spec["vehicles"]
    assert isinstance(vehicles, list)
    plans = [GroundVehicle(str(v["vehicle"]), int(v["sysid"]), str(v["autopilot"]),
                           str(v["airframe"]), tuple((str(k), float(x)) for k, x in v["params"]))
             for v in vehicles]
    altitudes = {str(v["vehicle"]): float(v["altitude_m"]) for v in vehicles}
    epoch_utc = float(spec["epoch_utc"])  # type: ignore[arg-type]
    time_scale = float(spec["time_scale"])  # type: ignore[arg-type]

    def mission_time_s() -> float:
        return (clock.wall_s() - epoch_utc) * time_scale

    try:
        airborne = await take_off_fleet(plans, altitudes, int(spec["gcs_port"]),  # type: ignore[call-overload]
                                        mission_time_s, time_scale, print)
    except (TimeoutError, RuntimeError) as exc:
        print(f"sim.fleet.ground: {exc}", file=sys.stderr, flush=True)
        return ExitCode.FAILED
    out.write_text(json.dumps(airborne), encoding="utf-8")
    return ExitCode.OK


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sim.fleet.ground --spec FILE --out FILE``: the ground operator of a lockstep
    ground start, a participant of the run (its takeoffs on the run's virtual time, so the
    same every time); writes each vehicle's airborne mission time to ``--out``."""
    lockstep.join_from_env()  # before any clock is read
    parser = argparse.ArgumentParser(prog="python -m sim.fleet.ground")
    parser.add_argument("--spec", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    try:
        spec = json.loads(args.spec.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        print(f"sim.fleet.ground: {args.spec}: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    return lockstep.run(_fly_spec(spec, args.out))


if __name__ == "__main__":
    sys.exit(main())
