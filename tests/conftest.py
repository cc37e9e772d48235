"""Which tests may run two at a time (scripts/test runs them with pytest-xdist, then the rest
one at a time).

A test may share the machine when nothing it asserts depends on the wall clock: pure
computation, the end-to-end runs in lockstep (docs/lockstep.md), whose virtual time a busy CPU
slows but never shifts, and wall-clock tests whose every time limit only bounds a wait by
seconds (a busy neighbour makes them slower, not wrong). Everything timed tighter (real-time
runs, MAVSDK, rates and latencies, the stub's and the broker's own timing) runs alone. A test
in a shared module that runs on the wall clock carries ``@pytest.mark.realtime``.

The fixtures more than one module uses are here too: ``stub_factory`` and ``client`` (a stub and
a MAVLink peer, tests/helpers/stub.py and mav_client.py), ``broker_factory`` and ``mosquitto``
(tests/helpers/broker.py), and the session's ``paper_run``.

A test that starts processes (a stub, a companion, mosquitto, a fleet run, a CLI in a
subprocess) carries ``@pytest.mark.process`` (a module's ``pytestmark`` when all its tests do),
so that ``-m "not process"`` runs the in-process ones. Collection fails for a test that uses one
of ``PROCESS_FIXTURES`` without the mark; tests/test_process_marks.py checks that a module that
imports a way to start processes marks at least one test.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from companion.bus.topics import Topics
from sim.fleet.broker import Mosquitto
from sim.fleet.ports import free_udp_port
from tests.helpers.broker import TEST_FLEET, BrokerFactory
from tests.helpers.mav_client import MavClient
from tests.helpers.stub import (
    HOST_KIND_COUNT,
    STUB_AND_PORT_TIME_SCALE,
    StubFactory,
    StubHandle,
    start_stub,
)

if TYPE_CHECKING:
    from sim.fleet.run import FleetRun


SHARED_MODULES = frozenset({
    # pure computation
    "test_bus_lockstep_gate", "test_codec_fast_path", "test_companion_config", "test_compatibility",
    "test_course_lead", "test_course_refusals", "test_docs_references", "test_engage_gate",
    "test_fleet_guidance",
    "test_frames", "test_fuzz_bus", "test_fuzz_config", "test_fuzz_mavlink",
    "test_fuzz_mavlink_corpus", "test_fuzz_mavlink_framing", "test_geo",
    "test_geofence", "test_guidance_field", "test_guidance_properties", "test_guidance_step",
    "test_lifecycle", "test_log_survival", "test_logs_json", "test_metrics", "test_mode_discovery",
    "test_paper_scenario", "test_phase_keeping", "test_preflight_safety", "test_process_marks",
    "test_scenario_config",
    "test_signing_timestamps", "test_target_track", "test_telemetry", "test_telemetry_order",
    "test_wind", "test_errors", "test_backoff", "test_exit_codes", "test_jsonl_reader",
    "test_newcomer_results", "test_sweep",
    # on the wall clock, but with nothing timed tighter than seconds of slack that only bound a
    # wait (exit codes, messages, files, protocol content)
    "test_companion_cli", "test_launcher", "test_launcher_personalities", "test_links",
    "test_resources", "test_restarts", "test_security_config", "test_stub_codec",
    "test_stub_fuzz", "test_stub_params_cli", "test_systemd", "test_tlog",
    "test_udp_peer_pinning",
    # end-to-end runs in lockstep
    "test_autopilot_paths", "test_companion_e2e", "test_companion_loss", "test_distributed",
    "test_faults", "test_ground_start", "test_lockstep", "test_lockstep_runs",
    "test_restart_fail_closed", "test_suite_mavlink", "test_udp_flood_e2e",
})
PAPER_RUN_MODULES = frozenset({"test_companion_e2e", "test_lockstep_runs"})
"""Modules whose tests share the session's lockstep paper run (``paper_run`` below): kept on one
worker, so that it is flown once."""
PROCESS_FIXTURES = frozenset({
    # here
    "stub_factory", "stub_and_port", "broker_factory", "mosquitto", "paper_run",
    # a module's own
    "stubs", "paper_mavsdk", "lockstep_pair",
})
"""Fixtures that start processes: a test using one must carry ``@pytest.mark.process``."""


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "shared: may run beside another test (conftest.py)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    unmarked = [f"{item.nodeid} (uses {', '.join(sorted(PROCESS_FIXTURES & set(used)))})"
                for item in items
                if (used := getattr(item, "fixturenames", ()))
                and PROCESS_FIXTURES & set(used) and item.get_closest_marker("process") is None]
    if unmarked:
        raise pytest.UsageError(
            "tests that start processes (a fixture in PROCESS_FIXTURES, tests/conftest.py) must "
            "carry @pytest.mark.process (or the module's pytestmark):\n  " + "\n  ".join(unmarked))
    for item in items:
        module = item.module.__name__.rsplit(".", 1)[-1] if item.module else ""
        if module in SHARED_MODULES and item.get_closest_marker("realtime") is None:
            item.add_marker(pytest.mark.shared)
            if module in PAPER_RUN_MODULES:
                item.add_marker(pytest.mark.xdist_group("paper-run"))


@pytest.fixture(scope="session")
def paper_run(tmp_path_factory: pytest.TempPathFactory) -> FleetRun:
    """The paper scenario, 3 stubs + 1 companion at time scale 10 in lockstep, 600 s, its
    outputs written (no figures): one run shared by the end-to-end criteria tests and the
    determinism test, which flies a second one to compare. Over MAVLink the fleet starts 5-18 s
    late and the companion preset's safe obstacle sources detour further, so phase settles by
    420-480 s (criteria over the last 100 s)."""
    from sim.fleet.runs import fleet_with_companion  # noqa: PLC0415 (only where used)
    from tests.scenarios import PAPER_RUN_S, paper_mapping  # noqa: PLC0415

    out = tmp_path_factory.mktemp("paper")
    run = asyncio.run(fleet_with_companion(paper_mapping(), out, time_scale=10.0,
                                           duration_s=PAPER_RUN_S, lockstep=True))
    run.write_outputs(figures=False, until_s=PAPER_RUN_S)
    return run


@pytest.fixture
def stub_and_port() -> Iterator[tuple[StubHandle, int]]:
    """One stub at STUB_AND_PORT_TIME_SCALE whose API link sends to a free port, for a test
    that starts its own companion on that port; ended by pid after the test."""
    port = free_udp_port()
    stub = start_stub(api_remote_port=port,
                      extra=("--time-scale", f"{STUB_AND_PORT_TIME_SCALE:g}"))
    try:
        yield stub, port
    finally:
        stub.stop()


@pytest.fixture
def stub_kind() -> str:
    """What ``stub_factory`` starts: "single" (one ``sim stub`` process) or "host" (vehicle 0 of
    a ``sim stub --count 2`` host). A module runs its tests against both with
    ``pytestmark = pytest.mark.parametrize("stub_kind", STUB_KINDS)``."""
    return "single"


@pytest.fixture
def stub_factory(tmp_path: Path, stub_kind: str) -> Iterator[StubFactory]:
    """Start stubs (``start_stub`` keywords); every one is ended by pid after the test."""
    started: list[StubHandle] = []

    def make(**kwargs: object) -> StubHandle:
        kwargs.setdefault("log_dir", tmp_path / f"stub{len(started)}")
        if stub_kind == "host":
            kwargs.setdefault("host_count", HOST_KIND_COUNT)
        handle = start_stub(**kwargs)  # type: ignore[arg-type]
        started.append(handle)
        return handle

    yield make
    for handle in started:
        handle.stop()


@pytest.fixture
async def client() -> AsyncIterator[MavClient]:
    """A MAVLink peer (GCS ids 255/190) on a free port."""
    peer = await MavClient.open()
    yield peer
    peer.close()


@pytest.fixture
def broker_factory(tmp_path: Path) -> Iterator[BrokerFactory]:
    """Start brokers (``Mosquitto`` keywords); each is stopped by pid after the test."""
    started: list[Mosquitto] = []

    def make(**kwargs: Any) -> Mosquitto:
        kwargs.setdefault("topics", Topics(fleet=TEST_FLEET))
        broker = Mosquitto(tmp_path / f"broker{len(started)}", **kwargs)
        started.append(broker)
        broker.start()
        return broker

    yield make
    for broker in started:
        broker.stop()


@pytest.fixture
def mosquitto(broker_factory: BrokerFactory) -> Mosquitto:
    """A broker for fleet ``test`` with users uav1..uav3, operator, target, monitor."""
    return broker_factory(sysids=range(1, 4))
