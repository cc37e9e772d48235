"""MAVLink 2 signing: key files, the codec's checks, the stub requiring signatures (real UDP,
the stub as a process), the companion's link dropping unsigned telemetry, no key in any log,
no SETUP_SIGNING in a tlog.
"""

from __future__ import annotations

import asyncio
import subprocess
import sys
from pathlib import Path

import pytest

from companion.config.companion import VehicleLinkConfig
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.enums import MavCmd, MavResult
from companion.mavlink.link import LinkError
from companion.mavlink.links import open_link
from companion.mavlink.signing import Signing, SigningKeyError, load_key, signing_timestamp
from companion.mavlink.tlog import SETUP_SIGNING_MSG_ID, TlogWriter, frame_msg_id, read_tlog
from companion.mavlink.url import parse_link_url
from sim.fleet.ports import free_udp_port
from tests.helpers.mav_client import MavClient
from tests.helpers.processes import REPO_ROOT
from tests.helpers.stub import StubFactory, connect

KEY = bytes(range(0x40, 0x60))
WRONG_KEY = bytes(range(0xA0, 0xC0))


def key_file(tmp_path: Path, key: bytes = KEY, name: str = "uav.key", *, hex_text: bool = False,
             mode: int = 0o600) -> Path:
    path = tmp_path / name
    path.write_bytes((key.hex() + "\n").encode() if hex_text else key)
    path.chmod(mode)
    return path


def assert_no_key(text: str | bytes, key: bytes = KEY) -> None:
    data = text.encode() if isinstance(text, str) else text
    assert key not in data
    assert key.hex().encode() not in data.lower()


# -- key files -------------------------------------------------------------------------------

def test_key_file_raw_and_hex(tmp_path: Path) -> None:
    assert load_key(key_file(tmp_path)) == KEY
    assert load_key(key_file(tmp_path, name="hex.key", hex_text=True)) == KEY
    assert load_key(key_file(tmp_path, name="ro.key", mode=0o400)) == KEY


@pytest.mark.parametrize(("content", "mode", "needle"), [
    (KEY, 0o644, "group or others"),
    (KEY, 0o640, "group or others"),
    (KEY, 0o604, "group or others"),
    (KEY[:31], 0o600, "expected 32 raw bytes or 64 hex digits"),
    (KEY + b"x", 0o600, "expected 32 raw bytes"),
    (b"zz" * 32, 0o600, "expected 32 raw bytes"),
    (None, 0o600, "cannot read it"),
])
def test_key_file_refused_in_one_line_naming_it(tmp_path: Path, content: bytes | None,
                                                mode: int, needle: str) -> None:
    path = tmp_path / "bad.key"
    if content is not None:
        path.write_bytes(content)
        path.chmod(mode)
    with pytest.raises(SigningKeyError) as info:
        load_key(path)
    text = str(info.value)
    assert "\n" not in text and str(path) in text and needle in text
    assert_no_key(text)


def test_key_never_in_repr_or_config_dump(tmp_path: Path) -> None:
    path = key_file(tmp_path)
    signing = Signing.from_file(path, link_id=3)
    assert_no_key(repr(signing) + str(signing))
    assert str(path) in repr(signing)
    cfg = VehicleLinkConfig.model_validate({
        "name": "uav1", "link": "udpin://127.0.0.1:14540", "sysid": 1,
        "signing": {"key_file": str(path)}})
    assert cfg.signing is not None and cfg.signing.require and cfg.signing.link_id == 0
    assert_no_key(cfg.model_dump_json())
    with pytest.raises(ValueError, match="extra"):
        VehicleLinkConfig.model_validate({
            "name": "uav1", "link": "udpin://127.0.0.1:14540", "sysid": 1,
            "signing": {"key_file": str(path), "key": KEY.hex()}})


# -- the codec -------------------------------------------------------------------------------

def heartbeat(codec: MavlinkCodec) -> bytes:
    return codec.pack(codec.encoder.heartbeat_encode(6, 8, 0, 0, 4))


def test_codec_checks_signatures() -> None:
    signer = MavlinkCodec(1, 1, signing=Signing(KEY))
    checker = MavlinkCodec(255, 190, signing=Signing(KEY, require=True))
    frame = heartbeat(signer)
    assert frame[2] & 0x01 and len(frame) == 12 + frame[1] + 13  # signed
    assert [m.get_type() for m in checker.decode(frame).messages] == ["HEARTBEAT"]
    assert checker.decode(frame).rejects == ["bad_signature"]  # the same frame again: replay
    assert checker.decode(heartbeat(MavlinkCodec(2, 1))).rejects == ["unsigned"]
    wrong = MavlinkCodec(3, 1, signing=Signing(WRONG_KEY))
    assert checker.decode(heartbeat(wrong)).rejects == ["bad_signature"]
    # RADIO_STATUS is the one message accepted unsigned (MAVLink signing guide)
    plain = MavlinkCodec(4, 68)
    radio = plain.pack(plain.encoder.radio_status_encode(200, 190, 100, 90, 80, 0, 0))
    assert [m.get_type() for m in checker.decode(radio).messages] == ["RADIO_STATUS"]
    # require=False: sign outgoing, accept unsigned input
    lenient = MavlinkCodec(255, 191, signing=Signing(KEY, require=False))
    assert len(lenient.decode(heartbeat(MavlinkCodec(5, 1))).messages) == 1
    # a codec without a key reads signed frames (the signature is not checked)
    assert len(MavlinkCodec(255, 192).decode(heartbeat(signer)).messages) == 1


def test_outgoing_timestamps_follow_the_wall_clock() -> None:
    codec = MavlinkCodec(1, 1, signing=Signing(KEY, link_id=7))
    frames = [heartbeat(codec) for _ in range(3)]
    stamps = [int.from_bytes(f[-12:-6], "little") for f in frames]
    assert all(f[-13] == 7 for f in frames)  # link id
    assert stamps == sorted(set(stamps))
    assert abs(stamps[0] - signing_timestamp()) < 100_000  # within a second of now


# -- the stub requiring signatures (process, real UDP) ---------------------------------------

async def no_ack(peer: MavClient, sysid: int, command: int, *params: float) -> bool:
    try:
        await peer.command(sysid, command, *params, timeout_s=0.8)
    except TimeoutError:
        return True
    return False


@pytest.mark.process
async def test_stub_requiring_signatures(tmp_path: Path, stub_factory: StubFactory,
                                         client: MavClient) -> None:
    path = key_file(tmp_path)
    client.link.codec.set_signing(Signing(KEY))  # type: ignore[union-attr]
    stub = stub_factory(api_remote_port=client.port,
                        extra=("--signing-key", str(path), "--require-signing"))
    await connect(client, stub)
    hb = client.messages["HEARTBEAT"][-1]
    assert hb._header.incompat_flags & 0x01  # the stub signs its telemetry

    ack = await client.command(stub.sysid, MavCmd.COMPONENT_ARM_DISARM, 1)
    assert ack.result == MavResult.ACCEPTED

    # Different source ids: pymavlink keeps a timestamp per (link id, sysid, compid) stream.
    unsigned = await MavClient.open(remote=stub.api_address, sysid=250, compid=190)
    wrong = await MavClient.open(remote=stub.api_address, sysid=251, compid=190)
    wrong.link.codec.set_signing(Signing(WRONG_KEY, require=False))  # type: ignore[union-attr]
    try:
        for peer in (unsigned, wrong):
            assert await no_ack(peer, stub.sysid, MavCmd.COMPONENT_ARM_DISARM, 0)
            assert await no_ack(peer, stub.sysid, MavCmd.REQUEST_MESSAGE, 242)
            peer.send(mavlink2.MAVLink_set_mode_message(stub.sysid, 1, 0))
            peer.send(mavlink2.MAVLink_param_set_message(
                stub.sysid, 1, b"COM_OF_LOSS_T", 5.0, mavlink2.MAV_PARAM_TYPE_REAL32))
            for _ in range(5):
                peer.setpoint(stub.sysid, type_mask=0x05C7, vx=3.0)
        await asyncio.sleep(0.3)
        ack = await client.command(stub.sysid, MavCmd.COMPONENT_ARM_DISARM, 1)
        assert ack.result == MavResult.ACCEPTED  # the signed peer is still heard
    finally:
        unsigned.close()
        wrong.close()

    assert stub.stop() == 0
    summary = stub.summary()
    rejected = summary["rejected_by_reason"]
    assert rejected.get("api:unsigned", 0) >= 2 + 2 + 5
    assert rejected.get("api:bad_signature", 0) >= 2 + 2 + 5
    assert "SET_POSITION_TARGET_LOCAL_NED" not in summary.get("received", {})
    assert "PARAM_SET" not in summary.get("received", {})
    assert summary["final_state"]["armed"]  # the unsigned / wrong-key disarm never acted
    for text in (stub.child.stderr_text, "\n".join(stub.child.lines),
                 (stub.log_dir / "summary.json").read_text()):  # type: ignore[operator]
        assert_no_key(text)


def run_stub_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sim.stub", "--api-bind", "127.0.0.1:0",
                           "--no-gcs", *args], cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=15, check=False)


@pytest.mark.process
def test_stub_cli_key_errors(tmp_path: Path) -> None:
    loose = key_file(tmp_path, name="loose.key", mode=0o644)
    res = run_stub_cli("--signing-key", str(loose), "--require-signing")
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and str(loose) in lines[0] and "chmod 600" in lines[0]
    assert_no_key(res.stderr + res.stdout)
    res = run_stub_cli("--require-signing")
    assert res.returncode == 2 and "--signing-key" in res.stderr


# -- the companion's link ------------------------------------------------------------------

async def companion_link_receives(stub_factory: StubFactory, codec: MavlinkCodec,
                                  stub_extra: tuple[str, ...], wait_s: float
                                  ) -> tuple[list[MAVLinkMessage], dict[str, int]]:
    port = free_udp_port()
    link = await open_link(parse_link_url(f"udpin://127.0.0.1:{port}"), codec, name="uav1")
    got: list[MAVLinkMessage] = []
    link.on_message = got.append
    try:
        stub_factory(api_remote_port=port, extra=stub_extra)
        deadline = asyncio.get_running_loop().time() + wait_s
        while asyncio.get_running_loop().time() < deadline and not (got and stub_extra):
            await asyncio.sleep(0.05)
        return got, dict(link.stats.rejects)
    finally:
        await link.close()


@pytest.mark.process
async def test_companion_drops_unsigned_telemetry(tmp_path: Path,
                                                  stub_factory: StubFactory) -> None:
    path = key_file(tmp_path)
    require = Signing.from_file(path, require=True)
    got, rejects = await companion_link_receives(stub_factory, MavlinkCodec(1, 191,
                                                 signing=require), (), 2.0)
    assert got == [] and rejects.get("unsigned", 0) >= 3  # heartbeats and telemetry dropped
    got, rejects = await companion_link_receives(
        stub_factory, MavlinkCodec(1, 191, signing=require), ("--signing-key", str(path)), 10.0)
    assert got and "HEARTBEAT" in {m.get_type() for m in got}
    wrong = key_file(tmp_path, WRONG_KEY, name="wrong.key")
    got, rejects = await companion_link_receives(
        stub_factory, MavlinkCodec(1, 191, signing=require), ("--signing-key", str(wrong)), 2.0)
    assert got == [] and rejects.get("bad_signature", 0) >= 3


async def test_session_refuses_a_bad_key_file_as_a_link_error(tmp_path: Path) -> None:
    from companion.clock import MissionClock  # noqa: PLC0415
    from companion.config.companion import CompanionConfig  # noqa: PLC0415
    from companion.fleet.service import FleetService  # noqa: PLC0415

    loose = key_file(tmp_path, mode=0o644)
    config = CompanionConfig.model_validate({
        "vehicles": [{"name": "uav1", "link": f"udpin://127.0.0.1:{free_udp_port()}",
                      "sysid": 1, "signing": {"key_file": str(loose)}}],
        "target": {"start_m": [0, 0], "velocity_m_s": [0, 0]}})
    service = FleetService(config, dry_run=True, log_dir=None, source="test")
    session = service.sessions[0]
    assert isinstance(session.clock, MissionClock)
    with pytest.raises(LinkError) as info:
        await session.open()
    text = str(info.value)
    assert "\n" not in text and str(loose) in text and "signing" in text
    assert_no_key(text)
    await session.close()


@pytest.mark.process
async def test_session_with_unsigned_vehicle_never_connects(tmp_path: Path,
                                                             stub_factory: StubFactory) -> None:
    """A vehicle whose telemetry is unsigned stays unreachable (never commanded), and the
    error says why; the same session set-up with a signing stub connects."""
    from companion.config.companion import CompanionConfig  # noqa: PLC0415
    from companion.fleet.service import FleetService  # noqa: PLC0415
    from companion.vehicle.session import VehicleUnreachableError  # noqa: PLC0415

    path = key_file(tmp_path)

    def service(port: int) -> FleetService:
        config = CompanionConfig.model_validate({
            "vehicles": [{"name": "uav1", "link": f"udpin://127.0.0.1:{port}", "sysid": 1,
                          "signing": {"key_file": str(path)}}],
            "target": {"start_m": [0, 0], "velocity_m_s": [0, 0]},
            "watchdogs": {"connect_timeout_s": 2.0}})
        return FleetService(config, dry_run=True, log_dir=None, source="test")

    port = free_udp_port()
    session = service(port).sessions[0]
    await session.open()
    try:
        stub_factory(api_remote_port=port)
        with pytest.raises(VehicleUnreachableError, match=r"dropped [1-9]\d* unsigned"):
            await session.wait_connected()
        assert session.setpoints_sent == 0 and session.telemetry.heartbeat_arrival_s is None
    finally:
        await session.close()

    port = free_udp_port()
    session = service(port).sessions[0]
    await session.open()
    try:
        stub_factory(api_remote_port=port, extra=("--signing-key", str(path)))
        session.watchdogs = session.watchdogs.model_copy(update={"connect_timeout_s": 10.0})
        await session.wait_connected()
        assert session.signing_rejects == {"unsigned": 0, "bad_signature": 0}
    finally:
        await session.close()


# -- tlog --------------------------------------------------------------------------------------

def test_tlog_never_holds_setup_signing_or_the_key(tmp_path: Path) -> None:
    codec = MavlinkCodec(1, 191, signing=Signing(KEY))
    setup = codec.pack(codec.encoder.setup_signing_encode(1, 1, list(KEY), signing_timestamp()))
    assert frame_msg_id(setup) == SETUP_SIGNING_MSG_ID and KEY in setup
    path = tmp_path / "uav1.tlog"
    with TlogWriter(path) as tlog:
        assert not tlog.write(setup, outgoing=True)
        assert not tlog.write(setup, outgoing=False)
        assert tlog.write(heartbeat(codec), outgoing=True)
        assert tlog.frames_skipped == 2 and tlog.frames_written == 1
    assert_no_key(path.read_bytes())
    assert [m.get_type() for _, m in read_tlog(path)] == ["HEARTBEAT"]
