"""This process's side of the lockstep protocol (Participant): joins the authority's run,
accounts for the datagrams its sockets send and receive, starts each step when what it owes
has arrived and reports the step done when the process is idle."""

from __future__ import annotations

import logging
import math
import os
import socket
import sys
import time
from typing import Any

from companion.exit_codes import ExitCode
from companion.lockstep.loop import (
    DatagramProxy,
    LockstepLoop,
    StepSelector,
    VirtualTime,
    next_timer,
)
from companion.lockstep.protocol import (
    CLOCK_RESOLUTION_S,
    ORPHAN_WALL_S,
    TIME_EPS_S,
    TIMER_SLACK_S,
    WAIT_REPORT_WALL_S,
    Address,
    Gate,
    LockstepError,
    addr_key,
    decode,
    encode,
    pair_key,
    parse_key,
)

log = logging.getLogger("companion.lockstep")


class Participant:
    """This process's side of the lockstep protocol."""

    def __init__(self, authority: Address, name: str) -> None:
        self.authority = authority
        self.name = name
        self.time = VirtualTime()
        self.step = -1
        self.step_end_s = -math.inf
        """Virtual time the step ends at: timers before it run in it, at their own times."""
        self.detached = False
        self.muted = False
        """Left the run mid-way (ended or killed on purpose): its datagrams go nowhere."""
        self.jobs = 0
        self.joining = True
        """In the step this process joined in (its sends wait for the next step)."""
        self.held_sends: list[tuple[Any, DatagramProxy, bytes, Any]] = []
        self.loop: LockstepLoop | None = None
        self._ctl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._ctl.bind((authority[0], 0))
        self._ctl.setblocking(False)
        self._proxies: list[DatagramProxy] = []
        self._sent: dict[str, int] = {}
        self._pending: dict[str, Any] | None = None
        """An advance whose expected datagrams have not all arrived yet."""
        self._outstanding: dict[str, int] = {}
        """While an advance is pending: its datagrams still to come, per source>destination,
        counted down as they arrive (a check of every expectation per datagram is quadratic
        in the sockets: a 200-vehicle companion spent its steps in it)."""
        self._by_local: dict[str, DatagramProxy] | None = None
        """The proxies by local address (the first of each), rebuilt when one opens or closes."""
        self._reported = True
        """Step ``self.step`` reported done (True until the first advance)."""
        self._participant_socks: set[str] = set()
        self._gates: list[Gate] = []
        self._socks_changed = True
        self._blocked_since: float | None = None
        self._pinged_at: float | None = None
        self._wait_reported = False

    # -- set-up ------------------------------------------------------------------------------

    def join(self) -> None:
        """Say hello and block until the welcome: nothing of this process may read the time
        before it knows the run's."""
        self._send({"op": "hello", "name": self.name, "pid": os.getpid()})
        self._ctl.setblocking(True)
        self._ctl.settimeout(ORPHAN_WALL_S)
        try:
            while True:
                data, _ = self._ctl.recvfrom(65536)
                msg = decode(data)
                if msg.get("op") == "advance":
                    break
        except TimeoutError:
            raise LockstepError(f"no welcome from the lockstep authority at "
                                f"{addr_key(self.authority)} within {ORPHAN_WALL_S:.0f} s"
                                ) from None
        finally:
            self._ctl.setblocking(False)
        self.time.wall_offset_s = float(msg["wall_offset_s"])
        self._advance(msg)

    def attach(self, loop: LockstepLoop) -> None:
        self.loop = loop
        loop.add_reader(self._ctl.fileno(), self._on_control)
        wake = getattr(loop, "_ssock", None)  # the loop's self-pipe (signals, threads)
        selector = loop._selector  # type: ignore[attr-defined]
        assert isinstance(selector, StepSelector)
        selector.quiet_on([self._ctl.fileno()] + ([wake.fileno()] if wake is not None else []))

    def work_queued(self) -> bool:
        return bool(getattr(self.loop, "_ready", None))

    @property
    def reported(self) -> bool:
        """This step is reported done and no advance waits for datagrams."""
        return self._reported and self._pending is None

    def add_gate(self, gate: Gate) -> None:
        self._gates.append(gate)

    # -- accounting --------------------------------------------------------------------------

    def socket_opened(self, proxy: DatagramProxy) -> None:
        self._proxies.append(proxy)
        self._socks_changed = True
        self._by_local = None

    def socket_closed(self, proxy: DatagramProxy) -> None:
        if proxy in self._proxies:
            self._proxies.remove(proxy)
            self._socks_changed = True
            self._by_local = None
            if self._pending is not None:  # (a closed socket has nothing more to deliver)
                self._outstanding = self._missing(self._pending)

    def count_sent(self, src: Address, dst: Address) -> None:
        key = pair_key(src, dst)
        self._sent[key] = self._sent.get(key, 0) + 1

    def datagram_buffered(self, proxy: DatagramProxy, src: Address) -> None:
        if self._pending is None:
            return
        outstanding = self._outstanding
        if outstanding and proxy.local is not None:
            key = f"{addr_key(src)}>{addr_key(proxy.local)}"
            left = outstanding.get(key)
            if left is not None:
                if left > 1:
                    outstanding[key] = left - 1
                else:
                    del outstanding[key]
        if self._may_start(self._pending):
            self._start_step(self._pending)

    # -- the step ----------------------------------------------------------------------------

    def _on_control(self) -> None:
        while True:
            try:
                data, _ = self._ctl.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            try:
                msg = decode(data)
                op = msg["op"]
            except (ValueError, EOFError, KeyError, TypeError):
                log.error("lockstep: bad control message %r", data[:80])
                continue
            self._pinged_at = None
            if op == "advance":
                self._advance(msg)
            elif op == "detach":
                if msg.get("mute"):
                    self.muted = True
                self.detach()
            elif op == "ping":
                self._send({"op": "pong"})

    def _advance(self, msg: dict[str, Any]) -> None:
        socks = msg.get("socks")
        if socks is not None:
            self._participant_socks = set(socks)
        self._outstanding = self._missing(msg)
        if self._may_start(msg):
            self._start_step(msg)
        else:
            self._pending = msg
            self._wait_reported = False

    def _may_start(self, msg: dict[str, Any]) -> bool:
        """Has everything the step owes this process arrived (datagrams, gates)? (The
        datagrams from ``_outstanding``, which ``_advance`` set for ``msg``.)"""
        return not self._outstanding and all(g.arrived(self.step, msg) for g in self._gates)

    def _proxy_at(self, key: str) -> DatagramProxy | None:
        index = self._by_local
        if index is None:
            index = {}
            for proxy in self._proxies:
                if proxy.local is not None:
                    index.setdefault(addr_key(proxy.local), proxy)
            self._by_local = index
        return index.get(key)

    def _start_step(self, msg: dict[str, Any]) -> None:
        self._pending = None
        self._outstanding = {}
        previous = self.step
        self.step = int(msg["k"])
        self.time.now_s = float(msg["t"]) + TIME_EPS_S
        self.step_end_s = float(msg["end"])
        if self.joining and previous >= 0:
            self._send_held(counted=True)
        self._reported = False
        self._blocked_since = None
        self._wait_reported = False
        expect: dict[str, int] = msg.get("expect") or {}
        members = self._participant_socks
        # Deliver before the step's timers run (they run when this callback returns).
        for proxy in list(self._proxies):
            local = addr_key(proxy.local) if proxy.local is not None else ""
            for src, fifo in sorted(proxy.fifos.items()):
                skey = addr_key(src)
                # (a socket opened during the last step: what reached it is delivered whole,
                # the authority expects nothing of it, since a send may have gone before it)
                if skey in members and proxy.opened_step < previous:
                    n = min(expect.get(f"{skey}>{local}", 0), len(fifo))
                else:
                    n = len(fifo)  # from outside the run (a GCS, an operator): at once
                for _ in range(n):
                    proxy._deliver(fifo.popleft(), src)
        for gate in self._gates:
            gate.step_started(self.step, msg)

    def idle(self) -> bool:
        """Nothing is ready in the loop. True: virtual time moved to the loop's next timer,
        within this step (run it); else the step is reported done once jobs and gates allow,
        and the loop waits for I/O."""
        if self._pending is not None and self._may_start(self._pending):
            self._start_step(self._pending)  # (a gate's wait ended: its connection went down)
            return True
        if self._reported or self._pending is not None or self.jobs:
            self._note_blocked()
            return False
        loop = self.loop
        next_deadline_s = None if loop is None else next_timer(loop)
        if next_deadline_s is not None and next_deadline_s < self.time.now_s + CLOCK_RESOLUTION_S:
            # Due already (asyncio asked to wait a rounding error for it): run it at "now".
            # Moving time past it would make its time depend on whether the loop had other
            # work in that pass (then it is run at once): on how the datagrams and the step's
            # advance happened to arrive, which two runs do not share.
            return True
        if next_deadline_s is not None and next_deadline_s < self.step_end_s - TIMER_SLACK_S:
            self.time.now_s = max(self.time.now_s, next_deadline_s + TIME_EPS_S)
            return True
        for gate in self._gates:
            if not gate.ready(self.step):
                self._note_blocked()
                return False
        self._note_blocked()
        report: dict[str, Any] = {"op": "done", "k": self.step, "sent": self._sent,
                                  "next": next_deadline_s}
        for gate in self._gates:
            report["bus"] = gate.report()
            if gate.sent_barrier(self.step):
                report["bus_pub"] = True
        if self._socks_changed:
            report["socks"] = [[addr_key(p.local), p.opened_step] for p in self._proxies
                               if p.local is not None]
            self._socks_changed = False
        self._sent = {}
        self._reported = True
        self._send(report)
        return False

    def _note_blocked(self) -> None:
        if self._blocked_since is None:
            self._blocked_since = time.monotonic()

    def blocked_a_while(self) -> None:
        """The loop has waited BLOCK_WALL_S for I/O: say what for; find out whether the
        authority is still there."""
        now = time.monotonic()
        since = self._blocked_since if self._blocked_since is not None else now
        if not self.reported and not self._wait_reported and now - since > WAIT_REPORT_WALL_S:
            self._wait_reported = True
            what: dict[str, Any] = {}
            if self._pending is not None:
                what["datagrams"] = self._missing(self._pending)
            if self.jobs:
                what["executor_jobs"] = self.jobs
            for gate in self._gates:
                what.update(gate.waiting_for())
            self._send({"op": "waiting", "k": self.step, "missing": what})
        if now - since > ORPHAN_WALL_S / 2:
            if self._pinged_at is None:
                self._pinged_at = now
                self._send({"op": "ping"})
            elif now - self._pinged_at > ORPHAN_WALL_S / 2:
                sys.stderr.write(f"lockstep: the authority at {addr_key(self.authority)} "
                                 f"is gone (no answer for {ORPHAN_WALL_S:.0f} s): exiting\n")
                os._exit(ExitCode.LINK)

    def _missing(self, msg: dict[str, Any]) -> dict[str, int]:
        """Expected datagrams not here yet, per source>destination (a socket closed since
        has nothing to deliver)."""
        out = {}
        for key, n in (msg.get("expect") or {}).items():
            src, dst = key.split(">")
            proxy = self._proxy_at(dst)
            fifo = None if proxy is None else proxy.fifos.get(parse_key(src))
            have = 0 if fifo is None else len(fifo)
            if proxy is not None and have < n:
                out[key] = n - have
        return out

    def detach(self) -> None:
        """Run freely on real time from now: deliver what is buffered, pass everything on."""
        if self.detached:
            return
        self.detached = True
        self.time.detach()
        self._send_held(counted=False)
        for proxy in list(self._proxies):
            proxy.flush_all()
        for gate in self._gates:
            gate.detached()

    def _send_held(self, *, counted: bool) -> None:
        """The sends of the join step, now (``counted``: for the authority, unless detached)."""
        self.joining = False
        held, self.held_sends = self.held_sends, []
        if self.muted:
            return
        for send, proxy, data, addr in held:
            send(data, addr)
            if counted:
                proxy.sent(addr)

    def close(self) -> None:
        if self._ctl.fileno() < 0:
            return
        self._send({"op": "bye"})
        self._ctl.close()

    def _send(self, msg: dict[str, Any]) -> None:
        try:
            self._ctl.sendto(encode(msg), self.authority)
        except OSError as exc:
            log.warning("lockstep: cannot reach the authority: %s", exc)


