"""MAVLink 2 signing settings of one vehicle link (``vehicles[i].signing``).

Only the key file's path is configuration; the key itself is read when the link is set up
(companion.mavlink.signing) and never becomes part of the configuration, its dumps or logs::

    vehicles:
      - {name: uav1, link: "udpin://127.0.0.1:14540", sysid: 1,
         signing: {key_file: /etc/companion/uav1.key, require: true, link_id: 0}}
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class SigningConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    key_file: str = Field(min_length=1, description="32 raw bytes or 64 hex digits, mode 0600 "
                                                    "or stricter (not group/other readable)")
    require: bool = Field(True, description="drop incoming frames that are unsigned or badly "
                                            "signed (counted as unsigned / bad_signature)")
    link_id: int = Field(0, ge=0, le=255, description="the link id in outgoing signatures")
