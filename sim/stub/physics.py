"""Physics of many stub vehicles at once (the multi-vehicle host, ``sim.stub.host``).

A :class:`Physics` moves a set of airframes by one step ``dt`` under their demands: state in
(each airframe's), state out (written back into each airframe). :class:`ScalarPhysics` steps
each airframe on its own (what a non-batched model, a JSBSim aircraft, would do);
:class:`BatchedKinematics` advances every kinematic airframe of the set as one numpy batch per
step (the per-vehicle demand -> command logic stays the airframe's own: ``command``), with
the same states as N single steps (tests/test_stub_host.py).

:func:`advance_all` is the host's ``advance_to``: every vehicle core on to the last grid time
<= t, the vehicle logic per vehicle (``begin_step`` / ``post_step``), the airframes together.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from sim.stub.airframes import (
    Airframe,
    Demand,
    McCommand,
    MulticopterAirframe,
    UniCommand,
    UnicycleAirframe,
    integrate_unicycles,
)
from sim.stub.vehicle import VehicleCore


class Physics(Protocol):
    """Moves airframes one step: ``members[j]`` under ``demands[j]`` in ``winds[j]``."""

    def step(self, dt_s: float, members: Sequence[Airframe], demands: Sequence[Demand],
             winds: Sequence[tuple[float, float]]) -> None: ...


class ScalarPhysics:
    """Each airframe by its own ``step`` (a model that cannot batch)."""

    def step(self, dt_s: float, members: Sequence[Airframe], demands: Sequence[Demand],
             winds: Sequence[tuple[float, float]]) -> None:
        for frame, demand, wind in zip(members, demands, winds, strict=True):
            frame.step(demand, wind, dt_s)


class BatchedKinematics:
    """The stub's kinematic airframes in numpy batches: the multicopters' first-order lag and
    the unicycles' fleet kinematics as one array operation each per step. Airframes of any
    other kind are stepped on their own."""

    def step(self, dt_s: float, members: Sequence[Airframe], demands: Sequence[Demand],
             winds: Sequence[tuple[float, float]]) -> None:
        mc: list[tuple[MulticopterAirframe, McCommand]] = []
        uni: list[tuple[UnicycleAirframe, UniCommand]] = []
        for frame, demand, wind in zip(members, demands, winds, strict=True):
            if type(frame) is MulticopterAirframe:
                mc_cmd = frame.command(demand, wind)
                if mc_cmd is not None:
                    mc.append((frame, mc_cmd))
            elif type(frame) is UnicycleAirframe:
                uni_cmd = frame.command(demand, wind)
                if uni_cmd is not None:
                    uni.append((frame, uni_cmd))
            else:
                frame.step(demand, wind, dt_s)
        if mc:
            _multicopters(mc, dt_s)
        if uni:
            integrate_unicycles(uni, dt_s)


def _multicopters(batch: list[tuple[MulticopterAirframe, McCommand]], dt_s: float) -> None:
    """MulticopterAirframe.integrate, vectorised (the same operations element by element)."""
    frames = [f for f, _ in batch]
    cmd = np.array([c for _, c in batch], dtype=float)                 # (n, 4)
    vel = np.array([f._vel for f in frames], dtype=float)              # (n, 3)
    pos = np.array([f._pos for f in frames], dtype=float)              # (n, 3)
    psi = np.array([f._psi for f in frames], dtype=float)
    alpha = np.array([f.lag_alpha(dt_s) for f in frames], dtype=float)[:, None]
    vel = vel + (cmd[:, :3] - vel) * alpha
    pos = pos + vel * dt_s
    turn = cmd[:, 3]
    psi = psi + turn * dt_s
    # wrap_pi of each vehicle, as math.atan2(sin, cos) does it on one
    wrapped = [math.atan2(math.sin(a), math.cos(a)) for a in psi.tolist()]
    landed = (pos[:, 2] <= 0.0) & (vel[:, 2] <= 0.0)
    vel_l = vel.tolist()
    pos_l = pos.tolist()
    turn_l = turn.tolist()
    for j, f in enumerate(frames):
        f._state = None
        f._turn_rate = turn_l[j]
        f._psi = wrapped[j]
        if landed[j]:
            p = pos_l[j]
            f._pos = [p[0], p[1], 0.0]
            f._vel = [0.0, 0.0, 0.0]
            f._on_ground = True
        else:
            f._pos = pos_l[j]
            f._vel = vel_l[j]


def advance_all(vehicles: Sequence[VehicleCore], t_s: float, physics: Physics,
                judge: bool = True) -> None:
    """Every vehicle on to the last grid time <= ``t_s`` (each on its own grid index: the
    ones behind step first), one ``physics.step`` per grid step for all that move."""
    targets = [v.next_grid_k(t_s) for v in vehicles]
    while True:
        moving = [v for v, k in zip(vehicles, targets, strict=True) if v.k < k]
        if not moving:
            return
        if len({v.step_s for v in moving}) > 1:
            raise ValueError("advance_all: vehicles of one batch share a physics step")
        demands = [v.begin_step(judge) for v in moving]
        physics.step(moving[0].step_s, [v.airframe for v in moving], demands,
                     [v.wind_m_s for v in moving])
        for v in moving:
            v.post_step()
