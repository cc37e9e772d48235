"""The small MAVLink protocols a stub answers beside commands and setpoints: parameters
(list, read, set with the echo on every link), missions (always empty), TIMESYNC, PING and FTP
(every request NAKed). A mixin of ``sim.stub.server.StubServer``."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from companion.mavlink.dialect import MAVLinkMessage, mavlink2
from companion.mavlink.params import param_id_to_bytes, param_id_to_str
from companion.mavlink.udp import Address, UdpLink
from sim.stub.params import ParamStore

FTP_OPCODE_NAK = 129
FTP_ERROR_UNKNOWN_COMMAND = 9


class ProtocolServices:
    """Parameter, mission, time, ping and FTP handlers (``StubServer``'s state declared here)."""

    params: ParamStore

    if TYPE_CHECKING:
        def _targets_us(self, msg: MAVLinkMessage, with_component: bool = True) -> bool: ...
        def _reject(self, reason: str) -> None: ...
        def _broadcast(self, msg: MAVLinkMessage) -> None: ...

    # -- parameters --------------------------------------------------------------------------

    def _param_value(self, name: str) -> MAVLinkMessage:
        p = self.params
        return mavlink2.MAVLink_param_value_message(
            param_id_to_bytes(name), p.wire_value(name), int(p.spec(name).param_type), len(p),
            p.index_of(name))

    def _on_param_request_list(self, msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        if not self._targets_us(msg):
            return
        for name in self.params.names():
            link.send_to(self._param_value(name), addr)

    def _on_param_request_read(self, msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        if not self._targets_us(msg):
            return
        index = int(msg.param_index)
        name = self.params.name_at(index) if index >= 0 else param_id_to_str(msg.param_id)
        if not name or name not in self.params:
            self._reject("param_unknown")
            return
        link.send_to(self._param_value(name), addr)

    def _on_param_set(self, msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        if not self._targets_us(msg):
            return
        name = param_id_to_str(msg.param_id)
        if name not in self.params:
            self._reject("param_unknown")
            return
        reason = self.params.set_wire(name, float(msg.param_value))
        if reason is not None:
            self._reject(f"param_{reason}")
        # Echo the (possibly unchanged) value on every link, as PX4 does after a set.
        self._broadcast(self._param_value(name))

    # -- missions, time, ping, ftp -----------------------------------------------------------

    def _on_mission_request_list(self, msg: MAVLinkMessage, addr: Address, link: UdpLink
                                 ) -> None:
        if not self._targets_us(msg):
            return
        link.send_to(mavlink2.MAVLink_mission_count_message(
            msg.get_srcSystem(), msg.get_srcComponent(), 0, int(msg.mission_type)), addr)

    def _on_mission_clear_all(self, msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        if not self._targets_us(msg):
            return
        link.send_to(mavlink2.MAVLink_mission_ack_message(
            msg.get_srcSystem(), msg.get_srcComponent(), mavlink2.MAV_MISSION_ACCEPTED,
            int(msg.mission_type)), addr)

    def _on_timesync(self, msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        if int(msg.tc1) != 0:
            return  # a reply to someone's request, not for us
        link.send_to(mavlink2.MAVLink_timesync_message(time.monotonic_ns(), int(msg.ts1)), addr)

    def _on_ping(self, msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        if int(msg.target_system) != 0:
            return  # a response (or for someone else)
        link.send_to(mavlink2.MAVLink_ping_message(int(msg.time_usec), int(msg.seq),
                                                   msg.get_srcSystem(), msg.get_srcComponent()),
                     addr)

    def _on_ftp(self, msg: MAVLinkMessage, addr: Address, link: UdpLink) -> None:
        if not self._targets_us(msg):
            return
        req = bytes(msg.payload)
        seq = int.from_bytes(req[0:2], "little")
        payload = bytearray(251)
        payload[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
        payload[2] = req[2]                       # session
        payload[3] = FTP_OPCODE_NAK
        payload[4] = 1                            # size of data: one error code
        payload[5] = req[3]                       # req_opcode
        payload[12] = FTP_ERROR_UNKNOWN_COMMAND   # data[0]
        link.send_to(mavlink2.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), list(payload)), addr)
