"""pytest fixtures shared by the stub tests (import them into a test module by name)."""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable, Iterator
from pathlib import Path

import pytest

from tests.helpers.mav_client import MavClient
from tests.helpers.stub import StubHandle, start_stub

StubFactory = Callable[..., StubHandle]


@pytest.fixture
def stub_factory(tmp_path: Path) -> Iterator[StubFactory]:
    """Start stubs (``start_stub`` keywords); every one is ended by pid after the test."""
    started: list[StubHandle] = []

    def make(**kwargs: object) -> StubHandle:
        kwargs.setdefault("log_dir", tmp_path / f"stub{len(started)}")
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


async def connect(client: MavClient, stub: StubHandle) -> None:
    """Point the client at the stub and wait for its first HEARTBEAT."""
    assert client.link is not None
    client.link.remote = stub.api_address
    await client.wait_for("HEARTBEAT", timeout_s=15.0)
