"""Fuzzing the companion's MAVLink input path, from a received datagram to the setpoint sent.

Surface: what the companion does with a datagram from an autopilot. Each input is one datagram
handed to the real :class:`companion.mavlink.udp.UdpLink` (``datagram_received``: the codec's
decode, the per-reason reject counters) wrapped by the real
:class:`companion.mavlink.links.UdpMavlinkLink` (``_deliver``), into a real
:class:`companion.vehicle.session.VehicleSession` built by
:class:`companion.fleet.service.FleetService`
(telemetry, COMMAND_ACK, PARAM_VALUE, HEARTBEAT -> lifecycle; one vehicle writes a tlog),
and after every third datagram a service tick (``FleetService._tick``: wind estimate, fleet
guidance, geofence, lifecycle, the setpoint adapters, the frames packed and "sent" to a fake
datagram transport). The same bytes also go,
in random chunks, through the stream links' :class:`~companion.mavlink.stream.StreamParser`.

Random bytes almost never pass MAVLink's CRC, so most inputs are valid MAVLink 2 frames with a
correct CRC (pymavlink's own packer) of the messages the companion consumes, with hostile
field values (NaN, inf, float32 extremes, integer extremes, wrong sysid/compid, time_boot_ms
that jumps back or wraps, modes that toggle the control mode; frames signed with the fleet's
key, with a wrong key, unsigned or replayed, for the one vehicle that requires MAVLink 2
signing); the rest are those datagrams
mutated (bit flips, truncation, several frames and garbage in one datagram, splices) and plain
random bytes. Fleets: one vehicle per setpoint adapter (formulation B with the PX4 fixed-wing
carrot), and one without it (formulation A) with a geofence and an obstacle; each is rebuilt
every few thousand inputs so that no lifecycle stays taken over for good.

Invariants checked per input: no exception from the link, the session's handler or the tick
(the link would swallow a handler's exception and count it: that count must stay 0); stored
telemetry is finite and in range; every Setpoint of the tick is finite; every frame the
companion sent decodes and holds only finite floats; an unmutated datagram's frames are all
taken (by a signing vehicle: exactly the well-signed ones, perhaps a replay it cannot know
yet, never a forged or unsigned one); the stream parser never raises, keeps a bounded
buffer and decodes every frame of an unmutated datagram.

The generator and the harness are in tests/helpers/fuzz_mavlink.py; the regression corpus is
tests/test_fuzz_mavlink_corpus.py, the signing and framing properties
tests/test_fuzz_mavlink_framing.py.
"""


from __future__ import annotations

import tempfile
from pathlib import Path

import pytest

from tests.helpers.fuzz import DEFAULT_INPUTS, SLOW_INPUTS, fuzz_seed, input_count, run_fuzz
from tests.helpers.fuzz_mavlink import _TMP, ADAPTERS_B, MavGenerator
from tests.helpers.fuzz_mavlink_harness import MavHarness


async def _fuzz(count: int) -> None:
    with tempfile.TemporaryDirectory(prefix="fuzz-mavlink-", dir=_TMP) as tmp:
        await _fuzz_in(count, Path(tmp))


async def _fuzz_in(count: int, folder: Path) -> None:
    harness = MavHarness(folder)
    generate = MavGenerator(vehicles=len(ADAPTERS_B))
    report = run_fuzz("mavlink", count, fuzz_seed(), generate, harness.feed,
                      lambda case: case.datagram)
    assert report.inputs == count == harness.inputs
    harness.close()
    # The fuzzer must have reached the far end of the path, not only the decoder.
    assert harness.setpoints > count // 20, harness.setpoints
    assert harness.sent_checked > count // 20, harness.sent_checked
    assert report.outcomes["decoded:0"] < count // 2, report.outcomes


async def test_fuzz_mavlink_input_path() -> None:
    """Default tier: 100 000 datagrams (FUZZ_INPUTS overrides) through link, session, tick."""
    await _fuzz(input_count(DEFAULT_INPUTS))


@pytest.mark.slow
async def test_fuzz_mavlink_input_path_slow() -> None:
    await _fuzz(input_count(SLOW_INPUTS))
