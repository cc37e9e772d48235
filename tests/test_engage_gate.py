"""The engagement gate: the companion engages only an armed vehicle in the air, and gives up
one it commands only on a disarm or a landing that lasts, not on a land detector's hiccup or
a landed state that stopped coming (issue 12, vehicles on the ground)."""

from __future__ import annotations

from companion.config.geo import GeoOrigin
from companion.mavlink.enums import MavLandedState, MavModeFlag
from companion.telemetry import LANDED_FOR_S, LANDED_STATE_MAX_AGE_S, TelemetryState
from companion.vehicle.lifecycle import OffboardLifecycle, Phase

ARMED = int(MavModeFlag.CUSTOM_MODE_ENABLED | MavModeFlag.SAFETY_ARMED)


def _telemetry(armed: bool = True) -> TelemetryState:
    tel = TelemetryState(1, GeoOrigin())
    tel.base_mode = ARMED if armed else int(MavModeFlag.CUSTOM_MODE_ENABLED)
    return tel


def test_blocker_reasons_and_which_are_final() -> None:
    assert _telemetry(armed=False).engage_blocker(0.0, 1.0).final  # type: ignore[union-attr]
    tel = _telemetry()
    unknown = tel.engage_blocker(0.0, 1.0)
    assert unknown is not None and not unknown.final and "unknown" in unknown.reason
    tel.record_landed_state(int(MavLandedState.IN_AIR), 10.0)
    assert tel.engage_blocker(10.5, 1.0) is None
    stale = tel.engage_blocker(10.0 + LANDED_STATE_MAX_AGE_S + 0.1, 1.0)
    assert stale is not None and not stale.final and "stale" in stale.reason
    # a moment on the ground is not a landing; on the ground for LANDED_FOR_S is
    tel.record_landed_state(int(MavLandedState.ON_GROUND), 11.0)
    brief = tel.engage_blocker(11.0 + LANDED_FOR_S / 2, 1.0)
    assert brief is not None and not brief.final
    tel.record_landed_state(int(MavLandedState.ON_GROUND), 11.0 + LANDED_FOR_S)
    assert tel.engage_blocker(11.0 + LANDED_FOR_S, 1.0).final  # type: ignore[union-attr]
    # time scale: LANDED_FOR_S is mission time
    tel.record_landed_state(int(MavLandedState.IN_AIR), 20.0)
    tel.record_landed_state(int(MavLandedState.ON_GROUND), 20.0)
    assert tel.engage_blocker(20.01 + LANDED_FOR_S / 10, 10.0).final  # type: ignore[union-attr]
    tel.record_landed_state(int(MavLandedState.LANDING), 30.0)
    assert not tel.engage_blocker(30.0, 1.0).final  # type: ignore[union-attr]


def _commanded() -> OffboardLifecycle:
    lc = OffboardLifecycle(pre_stream_s=0.0)
    lc.on_heartbeat(0.0, False)
    lc.decide(0.0, True)
    lc.on_heartbeat(0.1, True)
    assert lc.phase == Phase.OFFBOARD
    return lc


def test_a_commanded_vehicle_is_given_up_only_on_a_final_block() -> None:
    lc = _commanded()
    d = lc.decide(1.0, True, "landed state stale", blocked_final=False)
    assert d.send_setpoint and lc.phase == Phase.OFFBOARD  # keeps guiding
    d = lc.decide(1.1, True, "landed state ON_GROUND", blocked_final=True)
    assert not d.send_setpoint and lc.phase == Phase.TAKEN_OVER
    # a vehicle not yet engaged is kept from engaging by any block, final or not
    lc = OffboardLifecycle(pre_stream_s=0.0)
    lc.on_heartbeat(0.0, False)
    d = lc.decide(0.0, True, "landed state unknown", blocked_final=False)
    assert not d.send_setpoint and not d.request_offboard and lc.phase == Phase.READY
    assert lc.blocked == "landed state unknown"
    assert lc.decide(0.1, True).send_setpoint and lc.blocked is None
