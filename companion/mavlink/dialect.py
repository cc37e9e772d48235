"""The one pymavlink dialect the project speaks: MAVLink 2, ``ardupilotmega``.

``ardupilotmega`` is ``common`` plus the ArduPilot messages, so a later ArduPilot personality
or companion link needs no second dialect. pymavlink is used only to encode and decode.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

MAVLinkMessage = mavlink2.MAVLink_message
MAVLinkBadData = mavlink2.MAVLink_bad_data
MAVLinkError = mavlink2.MAVError

__all__ = ["MAVLinkBadData", "MAVLinkError", "MAVLinkMessage", "mavlink2"]
