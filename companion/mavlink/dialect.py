"""The one pymavlink dialect the project speaks: MAVLink 2, ``all``.

``all`` is ``common`` plus the ArduPilot messages and ``development``, which carries the
standard modes protocol (AVAILABLE_MODES 435, CURRENT_MODE 436, AVAILABLE_MODES_MONITOR 437)
that current PX4 and ArduPilot answer; ``ardupilotmega`` lacks those. pymavlink is used only to
encode and decode.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import all as mavlink2

MAVLinkMessage = mavlink2.MAVLink_message
MAVLinkBadData = mavlink2.MAVLink_bad_data
MAVLinkError = mavlink2.MAVError

__all__ = ["MAVLinkBadData", "MAVLinkError", "MAVLinkMessage", "mavlink2"]
