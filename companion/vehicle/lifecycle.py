"""The offboard lifecycle of one vehicle, as pure logic (no I/O, no clock: times come in).

It follows PX4's offboard rules (mavlink-notes 1, 8: stream first, confirm the mode from the
HEARTBEAT, retry TEMPORARILY_REJECTED) and the product's safety rules: only an engaged, armed,
airborne vehicle is commanded; leaving the control mode while fresh setpoints were streamed is
a takeover, for good; after the companion's own loss it re-enters only under the resume
policy; a restart restores each vehicle from its record (companion/fleet/run_state.py). The
phases and rules: docs/operations.md, "The offboard lifecycle", "Engagement: who lets the
companion take a vehicle" and "What a restart does"."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class Phase(StrEnum):
    """The lifecycle phases (values as logged)."""

    WAITING = "waiting"
    """No heartbeat from the autopilot (yet, or any more)."""
    READY = "ready"
    """Connected; no fresh guidance to stream yet."""
    STREAMING = "streaming"
    """Streaming setpoints; OFFBOARD requested after the pre-stream, not yet confirmed."""
    OFFBOARD = "offboard"
    """The HEARTBEAT confirms OFFBOARD and the companion streams."""
    PAUSED = "paused"
    """The companion stopped streaming itself (stale data); the autopilot's failsafe acts."""
    HELD = "held"
    """After an own loss with resume disabled: the companion no longer commands."""
    TAKEN_OVER = "taken-over"
    """Left OFFBOARD while the companion streamed: never commanded again."""
    ENDED = "ended"
    """End of mission: no more setpoints."""
    OPERATOR_HOLD = "operator-hold"
    """An operator's hold command: the companion commanded the hold mode and waits for a
    resume (then it enters the control mode again as at the start)."""


@dataclass(frozen=True)
class Decision:
    """What to do this tick."""

    send_setpoint: bool
    request_offboard: bool
    event: str | None = None
    """A lifecycle event worth logging and announcing (STATUSTEXT), if any."""


@dataclass
class OffboardLifecycle:
    """One vehicle's offboard state machine."""

    pre_stream_s: float = 1.0
    retry_interval_s: float = 1.0
    auto_enter: bool = True
    resume_after_own_loss: bool = False
    fresh_stream_s: float = 0.5
    """A setpoint sent this recently means the companion was streaming "fresh"."""
    loss_timeout_s: float = 1.0
    """The autopilot's offboard-loss timeout (PX4 COM_OF_LOSS_T), read at pre-flight."""
    loss_modes: tuple[tuple[int, int], ...] | None = None
    """Modes the autopilot's loss failsafe switches to (None: not known, any)."""
    restart_loss_modes: tuple[tuple[int, int], ...] | None = None
    """The loss failsafe's modes as a restart judges them (no Hold of a concurrent failsafe
    delay: without a time window a Hold found at restart is a pilot's); None: loss_modes."""
    heartbeat_lag_s: float = 1.5
    """How late a HEARTBEAT may show a mode change (1 Hz heartbeats plus transit and the
    telemetry watchdog's jitter allowance: ``new_lifecycle``)."""

    phase: Phase = Phase.WAITING
    in_offboard: bool = False
    stream_started_s: float | None = None
    last_sent_s: float | None = None
    last_request_s: float | None = None
    requests: int = 0
    own_gap_end_s: float | None = None
    """When the companion's stream last resumed after a gap that may have tripped the
    autopilot's loss failsafe: one near the loss timeout, or any pause for stale data."""
    stale_pause: bool = False
    """The stream is paused because the companion's data went stale (not yet resumed)."""
    mode: tuple[int, int] | None = None
    """The autopilot's mode from its latest HEARTBEAT (None before one, or not known)."""
    restored_commanding: bool = False
    """Restarted: the previous companion process was commanding this vehicle (until picked
    up: the record keeps ``restored_phase`` meanwhile, so a second crash judges it again)."""
    restored_phase: Phase | None = None
    blocked: str | None = None
    """Why the vehicle may not be engaged (disarmed, on the ground), as last told."""
    engaged: bool = True
    """An operator (or a valid restart record) lets the companion take this vehicle; False:
    it waits for one, and is streamed only if already in the control mode."""
    _awaiting_said: bool = False

    # -- inputs -------------------------------------------------------------------------------

    def on_heartbeat(self, now_s: float, in_offboard: bool,
                     mode: tuple[int, int] | None = None) -> str | None:
        """The autopilot's HEARTBEAT: its mode decides offboard, takeover and own loss."""
        was = self.in_offboard
        self.in_offboard = in_offboard
        self.mode = mode
        if self.phase in (Phase.TAKEN_OVER, Phase.ENDED, Phase.HELD, Phase.OPERATOR_HOLD):
            return None
        if self.phase == Phase.WAITING:
            self.phase = Phase.READY
            return "connected"
        if in_offboard and self.phase == Phase.STREAMING:
            self.phase = Phase.OFFBOARD
            return "offboard confirmed"
        if was and not in_offboard:
            if (self.phase == Phase.OFFBOARD and self._streaming_fresh(now_s)
                    and not self._own_gap_explains(now_s, mode)):
                self.phase = Phase.TAKEN_OVER
                return "left OFFBOARD while streaming: takeover, no longer commanding"
            if self.phase in (Phase.OFFBOARD, Phase.PAUSED):
                self.stream_started_s = None
                if self.resume_after_own_loss:
                    self.phase = Phase.PAUSED
                    return "offboard lost after the companion stopped streaming; will resume"
                self.phase = Phase.HELD
                return "offboard lost after the companion stopped streaming; not resuming"
        return None

    def on_link_lost(self) -> str | None:
        """No heartbeat for the heartbeat timeout."""
        if self.phase in (Phase.TAKEN_OVER, Phase.ENDED, Phase.HELD, Phase.WAITING,
                          Phase.OPERATOR_HOLD):
            return None
        self.stream_started_s = None
        if self.phase == Phase.OFFBOARD and not self.resume_after_own_loss:
            self.phase = Phase.HELD
        else:
            self.phase = Phase.WAITING
        return "heartbeat lost"

    def operator_hold(self) -> str | None:
        """The operator asked for hold (the session commands the hold mode)."""
        if self.phase in (Phase.TAKEN_OVER, Phase.ENDED, Phase.OPERATOR_HOLD, Phase.WAITING):
            return None
        self.phase = Phase.OPERATOR_HOLD
        self.stream_started_s = None
        return "operator hold"

    def operator_resume(self) -> str | None:
        """The operator asked to resume (over the bus): start again as from connected
        (pre-stream, mode request). A takeover stays final. A vehicle held after its own loss
        resumes only under ``resume: after-own-loss``: the bus never lifts ``resume: never``
        (it lifts an operator's hold alone)."""
        if not (self.phase == Phase.OPERATOR_HOLD
                or (self.phase == Phase.HELD and self.resume_after_own_loss)):
            return None
        self.phase = Phase.READY
        return "operator resume"

    def engage(self, lift: bool = False) -> str | None:
        """An operator engages a vehicle that waits for one. ``lift``: an operator at the
        companion itself (``companion engage``) also lifts a takeover, a hold or an ended
        mission; the vehicle then starts again as from connected (pre-stream, mode request)."""
        if lift and self.phase in NOT_COMMANDABLE:
            was = self.phase
            self.phase = Phase.WAITING  # (READY again at the next HEARTBEAT)
            self.stream_started_s = None
            self.restored_commanding = False
            self.engaged = True
            return f"engaged by an operator ({was.value} lifted)"
        if self.engaged or self.phase in NOT_COMMANDABLE:
            return None
        self.engaged = True
        self._awaiting_said = False
        return "engaged by an operator"

    def restore(self, previous: Phase) -> str | None:
        """A restarted companion's record of this vehicle from its previous process (same
        mission). Returns an event to log, if any."""
        if previous in NOT_COMMANDABLE:
            self.phase = previous
            return f"restarted: {previous.value} before the restart, stays so"
        if previous in COMMANDING:
            self.restored_commanding = True
            self.restored_phase = previous
            return f"restarted: was {previous.value}; picking the vehicle up from telemetry"
        return None

    def _pick_up(self) -> str | None:
        """The first fresh tick after a restart that found this vehicle commanded: carry on,
        resume after the own loss, or leave a takeover alone. Returns the event."""
        self.restored_commanding = False
        if self.in_offboard:
            return "restarted: still in OFFBOARD, streaming again (no mode request)"
        modes = self.loss_modes if self.restart_loss_modes is None else self.restart_loss_modes
        if modes is None or self.mode is None or self.mode not in modes:
            # (unknown loss modes, ArduPilot's among them, whose guided loss keeps the mode:
            # any other mode is someone else's)
            self.phase = Phase.TAKEN_OVER
            mode = "unknown" if self.mode is None else list(self.mode)
            return (f"restarted: mode {mode} is not known to be the loss failsafe's: "
                    "a takeover, no longer commanding")
        if not self.resume_after_own_loss:
            self.phase = Phase.HELD
            return "restarted: offboard lost while the companion was down; not resuming"
        return "restarted: offboard lost while the companion was down; will resume"

    def end(self) -> str | None:
        if self.phase == Phase.ENDED:
            return None
        self.phase = Phase.ENDED
        return "end of mission"

    # -- the tick -----------------------------------------------------------------------------

    def decide(self, now_s: float, setpoint_fresh: bool,
               blocked: str | None = None, blocked_final: bool = True) -> Decision:
        """Whether to send this tick's setpoint and whether to ask for OFFBOARD now.
        ``blocked``: why the vehicle may not be engaged (disarmed, landed; None: armed and
        in the air): nothing is streamed nor requested. A vehicle that was commanded is given
        up for good when ``blocked_final`` (a disarm or a landing is not the companion's to
        undo); a passing block (a stale landed state, a moment on the ground) leaves it be."""
        if self.phase in (Phase.WAITING, Phase.TAKEN_OVER, Phase.ENDED, Phase.HELD,
                          Phase.OPERATOR_HOLD):
            return Decision(False, False)
        if blocked is not None and (blocked_final or not self.commanded):
            return self._blocked(blocked, blocked_final)
        self.blocked = None
        event = None
        if not self.engaged:
            # (not even one already in the control mode: on ArduPilot GUIDED is a ground
            # station's mode too, and OFFBOARD means somebody else's setpoints)
            said, self._awaiting_said = self._awaiting_said, True
            return Decision(False, False, None if said else AWAITING_ENGAGEMENT)
        if setpoint_fresh and self.restored_commanding and self.phase == Phase.READY:
            event = self._pick_up()
            if self.phase in NOT_COMMANDABLE:
                return Decision(False, False, event)
        if not setpoint_fresh:
            if self.phase in (Phase.STREAMING, Phase.OFFBOARD):
                self.phase = Phase.PAUSED if self.phase == Phase.OFFBOARD else Phase.READY
                self.stream_started_s = None
                self.stale_pause = True
                event = "stale data: setpoints stopped"
            return Decision(False, False, event)
        if self.phase in (Phase.READY, Phase.PAUSED):
            if self.phase == Phase.PAUSED and self.in_offboard:
                # Data fresh again before the autopilot's failsafe fired: carry on.
                self.phase = Phase.OFFBOARD
                event = "data fresh again: streaming"
            else:
                self.phase = Phase.STREAMING
                self.stream_started_s = now_s
                event = event or "streaming setpoints"
        request = False
        if (self.phase == Phase.STREAMING and self.auto_enter and not self.in_offboard
                and self.stream_started_s is not None
                and now_s - self.stream_started_s >= self.pre_stream_s
                and (self.last_request_s is None
                     or now_s - self.last_request_s >= self.retry_interval_s)):
            request = True
            self.last_request_s = now_s
            self.requests += 1
        if self.stale_pause or (
                self.last_sent_s is not None
                and now_s - self.last_sent_s >= OWN_GAP_FRACTION * self.loss_timeout_s):
            # Stale data means the link or the autopilot was disrupted: the autopilot's own
            # view of the gap can be longer than the companion's (it was stalled, or it got
            # the last setpoints late), so a loss failsafe it reports next is ours.
            self.own_gap_end_s = now_s
            self.stale_pause = False
        self.last_sent_s = now_s
        return Decision(True, request, event)

    @property
    def recorded_phase(self) -> Phase:
        """The phase a restart record keeps: a restored vehicle not yet picked up keeps its
        previous process's, so that a crash before the pick-up is judged the same way."""
        if self.restored_commanding and self.restored_phase is not None:
            return self.restored_phase
        return self.phase

    @property
    def commanded(self) -> bool:
        """The vehicle is in the companion's hands: OFFBOARD (or just lost it to the
        companion's own pause), or streamed to while in the control mode."""
        return self.phase in (Phase.OFFBOARD, Phase.PAUSED) or (
            self.phase == Phase.STREAMING and self.in_offboard)

    def _blocked(self, reason: str, final: bool = True) -> Decision:
        changed = reason != self.blocked
        self.blocked = reason
        if self.commanded or (final and self.restored_commanding):
            # (a restart's vehicle that landed or was disarmed meanwhile is given up too)
            self.phase = Phase.TAKEN_OVER
            self.restored_commanding = False
            return Decision(False, False, f"vehicle {reason}: no longer commanding")
        if self.phase == Phase.STREAMING:
            self.phase = Phase.READY
            self.stream_started_s = None
            return Decision(False, False, f"vehicle {reason}: setpoints stopped")
        return Decision(False, False, f"not engaging: vehicle {reason}" if changed else None)

    def _own_gap_explains(self, now_s: float, mode: tuple[int, int] | None) -> bool:
        if self.own_gap_end_s is None or now_s - self.own_gap_end_s > self.heartbeat_lag_s:
            return False
        return self.loss_modes is None or mode is None or mode in self.loss_modes

    def _streaming_fresh(self, now_s: float) -> bool:
        return self.last_sent_s is not None and now_s - self.last_sent_s <= self.fresh_stream_s


OWN_GAP_FRACTION = 0.8
"""A gap in the companion's own stream this close to the autopilot's loss timeout may have
tripped it: the companion's tick times and the autopilot's receive times differ by transit
and scheduling (a stalled companion process resumes on a late tick)."""

AWAITING_ENGAGEMENT = ("awaiting an operator's engagement (no valid record of this vehicle: "
                       "companion run --engage, or the bus's engage command)")

COMMANDING = frozenset({Phase.STREAMING, Phase.OFFBOARD, Phase.PAUSED})
"""Phases in which the companion streams (or just stopped streaming) to the vehicle."""

NOT_COMMANDABLE = frozenset({Phase.TAKEN_OVER, Phase.ENDED, Phase.HELD, Phase.OPERATOR_HOLD})
"""Phases in which the companion does not guide the vehicle (nor count it for spacing)."""
