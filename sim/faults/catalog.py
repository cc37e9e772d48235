"""The faults of the matrix (``FAULTS``; durations and times are mission seconds, the proxy
and the stubs run on mission time):

* ``loss-10``, ``loss-30``: 10 % / 30 % of datagrams lost, both directions, every vehicle;
* ``delay-100ms``: 100 ms +- 50 ms (uniform) one-way delay, both directions, every vehicle;
* ``dup-reorder``: 20 % duplicated and 20 % reordered, both directions, every vehicle;
* ``outage-3s``: nothing passes uav2's link for 3 s from t = 300 s;
* ``stub-restart``: uav2's stub ended (SIGTERM) at 300 s and a new process started with the
  same sysid and ports, picking the vehicle up where the old one left it (``--resume-flight``);
* ``companion-restart``: the companion killed (SIGKILL: a crash) at 300 s and started again on
  the same config and log folder: it rebuilds its state from telemetry
  (companion/fleet/run_state.py) and must not repeat an arm or a mode request already in effect;
* ``broker-restart``: distributed mode (a companion per vehicle, the target from the bus); the
  broker ended at 300 s and started again 5 s later on the same port;
* ``vehicle-lost``: uav2's stub ended for good at 250 s; the other two re-space to 180 deg.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Fault:
    """One row of the matrix."""

    name: str
    what: str
    impair: dict[str, list[str]] = field(default_factory=dict)
    """Vehicle name ("*": every vehicle) -> ``sim impair`` options."""
    at_s: float | None = None
    """When the fault strikes (mission s); None: for the whole run."""
    lasts_s: float = 0.0
    """How long it lasts (mission s) where it is a window (an outage)."""
    action: str | None = None
    """"restart <process>", "crash-restart <process>", "end <process>" at ``at_s``."""
    down_s: float = 0.0
    """How long a restarted process stays down (mission s)."""
    affected: tuple[str, ...] = ()
    """Vehicles whose recovery is measured (empty: every vehicle)."""
    recovery_bound_s: float | None = None
    """The stated time (mission s, README) until the affected vehicles are commanded in
    OFFBOARD again (a lost vehicle: until the others' phase gaps settle); slower fails. In
    lockstep, where a row gives the same figures every time: 2-3x the measured figure."""
    range_bound_s: float | None = None
    """The stated time until they are back within the range tolerance for good (lockstep)."""
    real_time_bounds_s: tuple[float | None, float | None] = (None, None)
    """``recovery_bound_s`` and ``range_bound_s`` for a run on the wall clock (--real-time):
    wider, since there a restarted process's start (1-2 wall s of Python imports) costs
    mission time and the machine's stalls shift every figure."""

    def bounds_s(self, lockstep: bool) -> tuple[float | None, float | None]:
        return ((self.recovery_bound_s, self.range_bound_s) if lockstep
                else self.real_time_bounds_s)
    distributed: bool = False
    time_scale: float = 10.0
    duration_s: float | None = None
    """Mission seconds of the run (None: 600 for faults that last the whole run, 900 for
    one-off faults: the paper's phase keeping takes 300-400 s to re-space a scrambled fleet)."""

    @property
    def run_s(self) -> float:
        if self.duration_s is not None:
            return self.duration_s
        return 600.0 if self.at_s is None else 900.0


def _all(*options: str) -> dict[str, list[str]]:
    return {"*": list(options)}


FAULTS: tuple[Fault, ...] = (
    Fault("loss-10", "10 % loss, both directions", _all("--loss", "0.1")),
    Fault("loss-30", "30 % loss, both directions", _all("--loss", "0.3")),
    Fault("delay-100ms", "100 +- 50 ms delay, both directions",
          _all("--delay", "0.1", "--jitter", "0.05")),
    Fault("dup-reorder", "20 % duplicated, 20 % reordered",
          _all("--duplicate", "0.2", "--reorder", "0.2")),
    # At time scale 5 the run's widened watchdogs (telemetry 1.5 s, COM_OF_LOSS_T 1.8 s) are
    # shorter than the outage, so it does stop the stream and trip the failsafe.
    Fault("outage-3s", "3 s outage on uav2's link", {"uav2": ["--outage", "300,3"]},
          at_s=300.0, lasts_s=3.0, affected=("uav2",), recovery_bound_s=5.5, range_bound_s=45.0,
          real_time_bounds_s=(10.0, 60.0), time_scale=5.0),
    # Down for 5 s: a PX4 SITL reboot takes longer than that, and a real-time run's process
    # start alone takes 1-2 wall s (10-20 mission s at time scale 10); a lockstep start takes
    # no mission time, so the down time is stated. The new process picks the vehicle up where
    # the old one left it, 5 s later: the target has moved 50 m, so how far off the circle it
    # comes back depends on where on the orbit it was. With phase-pi (the default since the
    # guidance issue) uav2 is then south-east of the target (which flies north) and comes back
    # 37 m out and 25 deg behind, and the field closes at 2.3 m/s there: in range 8.6 s after
    # the fault (1.6 s with the paper's law, back about on the circle); the bound is 2.3x that.
    Fault("stub-restart", "uav2's stub restarted (new process, same sysid)", at_s=300.0,
          action="restart stub-2", down_s=5.0, affected=("uav2",), recovery_bound_s=3.0,
          range_bound_s=20.0, real_time_bounds_s=(30.0, 120.0)),
    # Down for 5 s: systemd's RestartSec (scripts/companion.service) after the crash.
    Fault("companion-restart", "companion killed and restarted", at_s=300.0,
          action="crash-restart companion", down_s=5.0, recovery_bound_s=15.0,
          range_bound_s=135.0, real_time_bounds_s=(45.0, 180.0)),
    # (back in range 15.1 s after the broker's return with 25 ms steps, 47.1 s with 50 ms)
    Fault("broker-restart", "broker down 5 s and restarted (distributed)", at_s=300.0,
          action="restart broker", down_s=5.0, recovery_bound_s=2.0, range_bound_s=45.0,
          real_time_bounds_s=(30.0, 120.0), distributed=True, time_scale=5.0),
    # (1.6x the measured 160 s: 2x would pass a run that never re-spaced before its end)
    Fault("vehicle-lost", "uav2 lost for good", at_s=250.0, action="end stub-2",
          affected=("uav2",), recovery_bound_s=250.0, real_time_bounds_s=(250.0, None),
          duration_s=600.0),
)
FAULT_NAMES = tuple(f.name for f in FAULTS)


def fault_by_name(name: str) -> Fault:
    for f in FAULTS:
        if f.name == name:
            return f
    raise KeyError(f"no fault {name!r} (faults: {', '.join(FAULT_NAMES)})")


def impair_for(fault: Fault, vehicles: Sequence[str]) -> dict[str, list[str]]:
    """Each vehicle's ``sim impair`` options under ``fault`` (its own entry, else ``*``)."""
    out: dict[str, list[str]] = {}
    for name in vehicles:
        opts = fault.impair.get(name, fault.impair.get("*"))
        if opts is not None:
            out[name] = list(opts)
    return out
