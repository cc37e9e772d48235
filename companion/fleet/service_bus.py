"""The fleet service on the bus (a part of companion.fleet.service.FleetService): the vehicle
states it publishes, and the operator commands and obstacle sets that arrive, applied between
ticks."""

from __future__ import annotations

import asyncio
import logging
import math
from typing import Any

from companion.bus.fleet_bus import FleetBus
from companion.bus.messages import OperatorCommand, VehicleState
from companion.clock import monotonic_s
from companion.fleet.fleet_guidance import GroupedGuidance, TickResult
from companion.fleet.service_logs import ServiceLogs
from companion.guidance import GuidanceParams, ObstacleSet
from companion.vehicle.lifecycle import Phase
from companion.vehicle.protocol import Session

log = logging.getLogger("companion")


class ServiceBus(ServiceLogs):
    """Bus traffic of a FleetService (its fields)."""

    params: GuidanceParams
    obstacles: ObstacleSet
    guidance: GroupedGuidance
    _tasks: set[asyncio.Task[None]]

    def _bus_state(self, bus: FleetBus, result: TickResult, i: int, s: Session,
                   t_s: float) -> VehicleState | None:
        tel = s.telemetry.position
        if tel is None or s.telemetry.heading_rad is None:
            return None
        lead = max((monotonic_s() - tel.arrival_s) * self.clock.time_scale, 0.0)
        c = result.commands

        def opt(x: float) -> float | None:
            return float(x) if math.isfinite(float(x)) else None

        try:
            return VehicleState(
                v=1, sysid=s.config.sysid, name=s.name, seq=bus.next_seq(s.config.sysid),
                t_s=t_s, x_m=tel.x_m + tel.vx_m_s * lead, y_m=tel.y_m + tel.vy_m_s * lead,
                h_m=tel.h_m, vx_m_s=tel.vx_m_s, vy_m_s=tel.vy_m_s,
                psi_rad=s.telemetry.heading_rad, phase_rad=opt(c.phase_rad[i]),
                range_m=opt(c.range_m[i]), lifecycle=s.lifecycle.phase.value,
                fresh=bool(result.fresh[i]))
        except ValueError:  # out of the schema's ranges: say nothing rather than garbage
            return None

    def _apply_bus(self, bus: FleetBus) -> None:
        """Operator commands and obstacle sets that arrived since the last tick (signed and
        checked by the Inbox). A command applies to the sessions it is addressed to (a
        sysid, or "fleet"); a bus obstacle set is added to the configured obstacles, which
        the bus can never remove."""
        while bus.commands:
            cmd = bus.commands.popleft()
            targets = [s for s in self.sessions if cmd.to in ("fleet", s.config.sysid)]
            if not targets:  # another companion's vehicle
                continue
            fields = {"cmd": cmd.cmd, "value": cmd.value, "seq": cmd.seq, "to": cmd.to}
            try:
                self._apply_command(cmd, targets)
            except Exception as exc:  # a bug here must not end the flight's guidance
                log.exception("operator command failed")
                self._on_bus_event("operator command failed", {**fields, "problem": repr(exc)})
                continue
            self._on_bus_event("operator command", fields)
        if bus.obstacles_changed and bus.obstacles is not None:
            bus.obstacles_changed = False
            configured = {o.id for o in self.config.obstacles}
            clash = sorted(o.id for o in bus.obstacles.obstacles if o.id in configured)
            try:
                if clash:
                    raise ValueError(f"ids {', '.join(clash)[:200]} are configured obstacles: "
                                     "the bus cannot replace them")
                obstacles = ObstacleSet.compile(
                    [o.to_obstacle(self.config.origin)
                     for o in [*self.config.obstacles, *bus.obstacles.obstacles]])
            except ValueError as exc:  # geometry the schema let through: keep the old set
                self._on_bus_event("obstacles refused", {"problem": str(exc),
                                                         "seq": bus.obstacles.seq})
            else:
                self.obstacles = obstacles
                self.guidance.set_obstacles(obstacles)
                self._on_bus_event("obstacles replaced", {
                    "count": obstacles.count, "configured": len(self.config.obstacles),
                    "from_bus": len(bus.obstacles.obstacles), "seq": bus.obstacles.seq})

    def _apply_command(self, cmd: OperatorCommand, targets: list[Session]) -> None:
        if cmd.cmd == "hold":
            for s in targets:
                task = asyncio.create_task(s.operator_hold())
                self._tasks.add(task)
                task.add_done_callback(self._tasks.discard)
        elif cmd.cmd == "resume":
            for s in targets:
                if s.lifecycle.phase == Phase.HELD and self.config.offboard.resume == "never":
                    self._on_event(s, "operator resume refused: offboard.resume is never",
                                   {"phase": s.lifecycle.phase.value})
                s.operator_resume()
        elif cmd.cmd == "engage":
            for s in targets:
                event = s.lifecycle.engage()
                if event is not None:
                    self._on_event(s, event, {"source": "bus"})
        elif cmd.cmd == "set_standoff_radius" and cmd.value is not None:
            self._set_params(standoff_radius_m=float(cmd.value))
        elif cmd.cmd == "set_orbit_sense" and cmd.value is not None:
            self._set_params(orbit_sense=int(cmd.value))

    def _set_params(self, **changes: Any) -> None:
        try:
            params = self.params.with_changes(**changes)  # validated again
        except (ValueError, TypeError) as exc:
            self._on_bus_event("operator command refused", {"changes": changes,
                                                            "problem": str(exc)})
            return
        self.params = params
        self.guidance.params = params
