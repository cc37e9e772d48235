"""The companion daemon's configuration (``companion run --config FILE``).

A YAML file with ``mission``, ``origin``, ``vehicles`` (each with its link URL: ``udpin://``,
``udpout://``, ``tcp://`` or ``serial:///dev/ttyX[:BAUD]``), ``guidance``, ``target``,
``obstacles``, ``rates``, ``watchdogs``, ``offboard``, ``end_of_mission`` and the optional
sections; every key but ``vehicles`` and ``target`` has a default, and all durations and rates
are mission time. Every key, with an example: configs/companion-example.yaml; the sections and
the link URLs: docs/operations.md, "The config file"."""

from __future__ import annotations

import ipaddress
import math
from typing import Literal
from urllib.parse import urlsplit

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from companion.clock import parse_epoch
from companion.config.geo import GeoOrigin
from companion.config.geofence import GeofenceConfig
from companion.config.groups import GroupConfig, GroupPlan, group_plans, group_problems
from companion.config.guidance import GuidanceConfig
from companion.config.names import VEHICLE_NAME_RULE, VehicleName, rotated_log_clashes
from companion.config.obstacles import ObstacleConfig
from companion.config.signing import SigningConfig
from companion.config.target import TargetConfig
from companion.logs import Rotation
from companion.mavlink.url import LinkUrl, parse_link_url

AdapterName = Literal["px4-multicopter", "px4-fw-course", "px4-fw-offboard",
                      "ardupilot-copter", "ardupilot-plane"]


class MissionConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    epoch: str = Field("now", description="UTC: 'now', unix seconds or ISO-8601")
    time_scale: float = Field(1.0, gt=0, description="mission seconds per wall second")
    duration_s: float | None = Field(None, gt=0, description="end the mission after this")

    @field_validator("epoch", mode="before")
    @classmethod
    def _epoch(cls, value: object) -> str:
        text = str(value)
        parse_epoch(text)  # raises ValueError with the reason
        return text


class VehicleLinkConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    # The name is a file name (LOGDIR/<name>.tlog) and goes into STATUSTEXT: the one rule of
    # companion.config.names, shared with the scenarios.
    name: VehicleName = Field(description="vehicle name: " + VEHICLE_NAME_RULE)
    link: str
    sysid: int = Field(ge=1, le=254, description="expected autopilot system id")
    adapter: AdapterName = Field(
        "px4-multicopter", description="command path (docs/autopilots.md: Setpoint adapters)")
    driver: Literal["pymavlink", "mavsdk"] = Field(
        "pymavlink", description="MAVLink library of the link; mavsdk for PX4 adapters only")
    altitude_m: float = Field(100.0, description="this vehicle's desired altitude (m)")
    stub: bool = Field(False, description="a stub autopilot: the companion may arm and take "
                                          "off by itself (never for a real aircraft)")
    signing: SigningConfig | None = Field(
        None, description="MAVLink 2 signing (key file path only; companion.config.signing)")

    @field_validator("link")
    @classmethod
    def _link(cls, value: str) -> str:
        parse_link_url(value)
        return value

    @model_validator(mode="after")
    def _driver(self) -> VehicleLinkConfig:
        if self.driver == "mavsdk" and self.adapter != "px4-multicopter":
            raise ValueError(f"driver mavsdk supports adapter px4-multicopter only, "
                             f"not {self.adapter}")
        # The MAVSDK link has no signing: accepting the key would fly unsigned.
        if self.driver == "mavsdk" and self.signing is not None:
            raise ValueError("signing is not supported with driver mavsdk (its link would "
                             "run unsigned): use driver pymavlink or remove signing")
        return self

    @property
    def link_url(self) -> LinkUrl:
        return parse_link_url(self.link)


class RatesConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    guidance_hz: float = Field(20.0, gt=0, le=100)
    heartbeat_hz: float = Field(1.0, gt=0, le=10)
    telemetry_hz: dict[str, float] = Field(
        # What the guidance needs, a little faster than its loop; high-rate streams it does
        # not use are turned off (0) so that a busy link or CPU carries only what matters
        # (PX4's ONBOARD link, the companion's, streams ATTITUDE_QUATERNION at 50 Hz).
        # GPS_RAW_INT and BATTERY_STATUS keep the autopilot's rate: a ground station that
        # shares the link through a router shows fix and battery from them.
        default_factory=lambda: {"GLOBAL_POSITION_INT": 25.0, "ATTITUDE": 25.0,
                                 "VFR_HUD": 4.0, "SYS_STATUS": 1.0,
                                 "EXTENDED_SYS_STATE": 1.0, "LOCAL_POSITION_NED": 0.0,
                                 "POSITION_TARGET_LOCAL_NED": 0.0,
                                 "ATTITUDE_QUATERNION": 0.0, "SYSTEM_TIME": 0.0},
        description="message name -> rate (Hz) requested with SET_MESSAGE_INTERVAL; "
                    "0 turns the stream off")

    @field_validator("telemetry_hz")
    @classmethod
    def _rates(cls, value: dict[str, float]) -> dict[str, float]:
        for name, hz in value.items():
            if not (math.isfinite(hz) and 0 <= hz <= 500):
                raise ValueError(f"{name}: rate must be in [0, 500] Hz (0 = off)")
        return value


class WatchdogConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    telemetry_timeout_s: float = Field(0.5, gt=0, description="older state: send nothing")
    heartbeat_timeout_s: float = Field(3.0, gt=0, description="vehicle counted as lost")
    target_timeout_s: float = Field(2.0, gt=0, description="older target: safe loiter")
    connect_timeout_s: float = Field(10.0, gt=0, description="first heartbeat at start")
    command_hold_s: float = Field(
        1.0, gt=0, description="command paths (px4-fw-course, ardupilot-plane): stale this "
                               "long -> command the autopilot's hold mode")


class OffboardConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    auto_arm: bool = Field(True, description="arm and take off vehicles marked stub: true")
    auto_enter: bool = Field(True, description="request OFFBOARD after the pre-stream")
    pre_stream_s: float = Field(1.0, ge=1.0, description="stream setpoints this long first")
    retry_interval_s: float = Field(1.0, gt=0)
    resume: Literal["never", "after-own-loss"] = Field(
        "never", description="re-enter OFFBOARD after a loss the companion caused itself "
                             "(its watchdog stopped the stream); a takeover is never resumed")


class PreflightConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    on_mismatch: Literal["warn", "refuse"] = "warn"
    concurrency: int = Field(
        32, ge=1, le=1024, description="vehicles started at once (connect, rates, parameter "
                                       "reads, checks); the others wait their turn")
    vehicle_timeout_s: float = Field(
        60.0, gt=0, description="one vehicle's whole start-up (from its turn: heartbeat "
                                "within watchdogs.connect_timeout_s, then rates, parameters "
                                "and checks): beyond it the vehicle is failed, the others go "
                                "on")
    accept_flyaway_risk: bool = Field(
        False, description="fly a course path (px4-fw-course, ardupilot-plane) although the "
                           "autopilot's own fence would not end a flight the companion can no "
                           "longer steer (warned at every start)")


class LoggingConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    jsonl: bool = True
    tlog: bool = True
    level: Literal["debug", "info", "warning", "error"] = "info"
    tick_format: Literal[1, 2] = Field(2, description="ticks.jsonl's format: 2 one columnar "
                                                      "line per tick, 1 one line per vehicle "
                                                      "per tick (docs/operations.md)")
    # Size-based rotation of the JSONL logs and tlogs (companion.logs.Rotation): the defaults
    # (100 MB x 5 files per log) hold about 5 hours of a 3-vehicle mission at 20 Hz.
    max_file_mb: float = Field(100.0, gt=0, description="rotate a log file beyond this size "
                                                          "(MB, 10^6 bytes)")
    files_kept: int = Field(5, ge=1, le=1000, description="files kept per log, the active "
                                                          "one included; the oldest deleted")

    def rotation(self) -> Rotation:
        return Rotation(max_bytes=max(1, round(self.max_file_mb * 1e6)), files=self.files_kept)


class BusConfig(BaseModel):
    """Distributed mode: one companion per aircraft, sharing states over an MQTT broker."""

    model_config = ConfigDict(extra="forbid")

    url: str = Field(description="mqtts://HOST:PORT (TLS, the system CA store or ca_file); "
                                 "mqtt://HOST:PORT plain text, loopback only unless insecure")
    fleet: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")
    prefix: str = Field("uavc/v1", description="topic prefix; v1 = the topic layout version")
    username: str | None = None
    password_file: str | None = Field(None, description="file holding the password (one line)")
    operator_key_file: str | None = Field(
        None, description="file holding the operator key (32 raw bytes or 64 hex digits, mode "
                          "0600) that signs operator commands and obstacle sets; absent: "
                          "both are refused")
    obstacles_max_age_s: float = Field(
        600.0, gt=0, description="a bus obstacle set older than this (its t_s) is refused")
    source_rate_hz: float = Field(
        50.0, gt=0, description="messages per second taken from one source (a vehicle's "
                                "topics, the target, cmd, obstacles); the excess is dropped")
    ca_file: str | None = Field(None, description="mqtts:// only: trust this CA (pinned) "
                                                  "instead of the system store")
    insecure: bool = Field(False, description="allow mqtt:// (plain text: the password crosses "
                                              "the network in clear) to a non-loopback host")
    state_hz: float = Field(10.0, gt=0, le=50, description="own state publish rate")
    neighbour_timeout_s: float = Field(
        2.0, gt=0, description="older neighbour state: excluded from the phase spacing")
    max_neighbours: int = Field(16, ge=1, le=254)
    target_from_bus: bool = Field(
        False, description="take the target from <prefix>/<fleet>/target/track (a tracker "
                           "turns detections into position and velocity) instead of `target`")
    target_max_age_s: float = Field(
        5.0, gt=0, description="the track predicted this long after its last detection")
    drift_warn_s: float = Field(0.5, gt=0, description="warn when a neighbour's time stamps "
                                                       "differ from ours by more")

    @field_validator("url")
    @classmethod
    def _url(cls, value: str) -> str:
        parts = urlsplit(value)
        # Checked first, and never echoed: the URL holds a password.
        if "@" in parts.netloc:
            raise ValueError("credentials in the URL are refused; put the user in "
                             "bus.username and the password in the file bus.password_file")
        try:
            port = parts.port
        except ValueError:
            port = None
        if parts.scheme not in ("mqtt", "mqtts") or not parts.hostname or port is None \
                or parts.path not in ("", "/") or parts.query or parts.fragment:
            extra = " and a path, query or fragment (not shown)" if (
                parts.path not in ("", "/") or parts.query or parts.fragment) else ""
            raise ValueError(f"broker URL must be mqtt://HOST:PORT or mqtts://HOST:PORT, got "
                             f"{parts.scheme or 'no scheme'}://{parts.hostname or 'no host'}"
                             f"{'' if port is None else f':{port}'}{extra}")
        return value

    @model_validator(mode="after")
    def _tls(self) -> BusConfig:
        parts = urlsplit(self.url)
        if parts.scheme == "mqtt" and self.ca_file is not None:
            raise ValueError("bus.ca_file needs an mqtts:// url (mqtt:// is plain text)")
        if parts.scheme == "mqtts" and self.insecure:
            raise ValueError("bus.insecure applies to mqtt:// only (mqtts:// is always "
                             "verified TLS): drop it")
        if parts.scheme == "mqtt" and not self.insecure and not is_loopback(parts.hostname):
            raise ValueError(f"bus.url mqtt://{parts.hostname} is plain text to a non-loopback "
                             f"host (the password would cross the network in clear): use "
                             f"mqtts:// or set bus.insecure: true")
        return self

    @property
    def tls(self) -> bool:
        """The scheme decides: mqtts:// is TLS (verified), mqtt:// is not."""
        return urlsplit(self.url).scheme == "mqtts"


def is_loopback(host: str | None) -> bool:
    """``localhost`` or a loopback IP address (127.0.0.0/8, ::1)."""
    if host is None:
        return False
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class CompanionConfig(BaseModel):
    """The whole companion config file."""

    model_config = ConfigDict(extra="forbid")

    mission: MissionConfig = Field(default_factory=MissionConfig)
    origin: GeoOrigin = Field(default_factory=GeoOrigin)
    vehicles: list[VehicleLinkConfig] = Field(min_length=1)
    guidance: GuidanceConfig = Field(default_factory=GuidanceConfig)
    target: TargetConfig | None = Field(
        None, description="scripted target (required unless bus.target_from_bus or groups)")
    groups: list[GroupConfig] | None = Field(
        None, min_length=1, description="several target groups, each with its target and "
                                        "vehicles (companion.config.groups); absent: one group")
    bus: BusConfig | None = Field(None, description="distributed mode (absent: one process "
                                                    "for the whole fleet)")
    obstacles: list[ObstacleConfig] = Field(default_factory=list)
    geofence: GeofenceConfig | None = Field(
        None, description="polygon and altitude band the guidance is clamped to "
                          "(companion.geofence); absent: no fence")
    wind_m_s: tuple[float, float] | None = Field(
        None, description="known wind (ENU m/s); absent: estimated from the fixed-wing "
                          "vehicles' telemetry (0 until the estimate converges)")
    rates: RatesConfig = Field(default_factory=RatesConfig)
    watchdogs: WatchdogConfig = Field(default_factory=WatchdogConfig)
    offboard: OffboardConfig = Field(default_factory=OffboardConfig)
    preflight: PreflightConfig = Field(default_factory=PreflightConfig)
    end_of_mission: Literal["hold", "return", "none"] = "hold"
    logging: LoggingConfig = Field(default_factory=LoggingConfig)

    @model_validator(mode="after")
    def _target(self) -> CompanionConfig:
        if self.groups is not None:
            if self.target is not None:
                raise ValueError("target: with groups, each group names its own target "
                                 "(groups[i].target): remove the top-level target")
            if self.bus is not None:
                raise ValueError("groups: not supported in distributed mode (bus): one "
                                 "companion per aircraft flies one group")
            problems = group_problems(self.groups, [v.name for v in self.vehicles],
                                      self.guidance)
            if problems:
                raise ValueError("; ".join(problems))
            return self
        if self.target is None and not (self.bus is not None and self.bus.target_from_bus):
            raise ValueError("target: required unless bus.target_from_bus is true")
        return self

    @model_validator(mode="after")
    def _unique(self) -> CompanionConfig:
        checks: list[tuple[str, list[object]]] = [
            ("vehicles: names", [v.name for v in self.vehicles]),
            ("vehicles: sysids", [v.sysid for v in self.vehicles]),
            ("obstacles: ids", [o.id for o in self.obstacles])]
        for what, values in checks:
            dup = sorted({str(x) for x in values if values.count(x) > 1})
            if dup:
                raise ValueError(f"{what} must be unique, repeated: {', '.join(dup)}")
        # A UDP link several vehicles name is one socket shared by their sysids (a radio
        # mesh, a MAVLink router: companion.mavlink.shared); a stream has one far end.
        for url in self.shared_link_urls():
            users = [v for v in self.vehicles if v.link_url == url]
            if url.scheme not in ("udpin", "udpout"):
                raise ValueError(f"vehicles: link {url} is named by "
                                 f"{', '.join(v.name for v in users)}: only a UDP link "
                                 f"(udpin/udpout) can be shared by several vehicles")
            mavsdk = [v.name for v in users if v.driver == "mavsdk"]
            if mavsdk:
                raise ValueError(f"vehicles: link {url} is shared, but {', '.join(mavsdk)} "
                                 f"use driver mavsdk, which opens a link of its own: use "
                                 f"driver pymavlink on a shared link")
        # A rotated log of vehicle "uav" is uav.1.tlog: the live tlog of a vehicle "uav.1".
        clash = rotated_log_clashes(v.name for v in self.vehicles)
        if clash:
            raise ValueError(f"vehicles: names {', '.join(clash)} would clash with the rotated "
                             f"logs of another vehicle (name.N.tlog): rename them")
        return self


    def shared_link_urls(self) -> set[LinkUrl]:
        """The link URLs more than one vehicle names (one socket each, shared)."""
        urls = [v.link_url for v in self.vehicles]
        return {u for u in urls if urls.count(u) > 1}

    def group_plans(self) -> list[GroupPlan]:
        """The target groups (one of every vehicle without ``groups``)."""
        return group_plans(self.groups, [v.name for v in self.vehicles], self.guidance,
                           self.target)


SCENARIO_ONLY_KEYS = ("duration_s", "dt_s", "guidance_period_s", "output")
"""Top-level keys of a simulator scenario (sim/world/scenario.py) that no companion config has."""


def scenario_file_hint(data: object) -> str | None:
    """When ``data`` (a file that is not a valid companion config) is a simulator scenario,
    the one line saying so; else None. A scenario has ``duration_s``/``dt_s``/``output`` at the
    top, or vehicles with a ``start`` and no ``link``."""
    if not isinstance(data, dict):
        return None
    keys = sorted(k for k in SCENARIO_ONLY_KEYS if k in data)
    vehicles = data.get("vehicles")
    starts = isinstance(vehicles, list) and bool(vehicles) and all(
        isinstance(v, dict) and "start" in v and "link" not in v for v in vehicles)
    if not keys and not starts:
        return None
    why = ", ".join([*keys, *(["vehicles with a start and no link"] if starts else [])])
    return (f"this is a scenario file of the simulator ({why}), not a companion config: run "
            "it with `sim scenario` or `sim fleet --companion` (which writes the companion "
            "config for it); a companion config is documented in "
            "configs/companion-example.yaml")
