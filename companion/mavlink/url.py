"""A vehicle link's URL (``udpin://``, ``udpout://``, ``tcp://``, ``serial://``): what the
transport (companion.mavlink.links) opens, parsed from the config's ``vehicles[i].link``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal
from urllib.parse import urlsplit

LinkScheme = Literal["udpin", "udpout", "tcp", "serial"]


@dataclass(frozen=True)
class LinkUrl:
    """A parsed vehicle link URL."""

    scheme: LinkScheme
    host: str
    port: int
    device: str = ""
    baud: int = 57600

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.scheme}://{self.host}:{self.port}"


def parse_link_url(text: str) -> LinkUrl:
    """Parse ``udpin://h:p``, ``udpout://h:p``, ``tcp://h:p`` or ``serial:///dev/x[:baud]``."""
    parts = urlsplit(text)
    scheme = parts.scheme
    if scheme == "serial":
        path = parts.path or parts.netloc
        device, _, baud = path.rpartition(":") if path.count(":") else (path, "", "")
        if not device:
            raise ValueError(f"serial link needs a device path: {text!r}")
        try:
            baud_rate = int(baud) if baud else 57600
        except ValueError:
            raise ValueError(f"bad baud rate in {text!r}") from None
        return LinkUrl("serial", "", 0, device, baud_rate)
    if scheme not in ("udpin", "udpout", "tcp"):
        raise ValueError(f"unknown link scheme {scheme!r} in {text!r} "
                         "(udpin://, udpout://, tcp://, serial://)")
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"bad port in {text!r}") from None
    if not parts.hostname or port is None:
        raise ValueError(f"link needs HOST:PORT: {text!r}")
    if scheme == "udpout" and parts.hostname == "0.0.0.0":
        raise ValueError(f"udpout needs a destination address, not 0.0.0.0: {text!r}")
    return LinkUrl(scheme, parts.hostname, port)  # type: ignore[arg-type]
