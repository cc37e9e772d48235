"""Bus payloads: JSON objects with a schema version, validated by pydantic models.

Every payload carries ``"v": 1`` (the schema version; required on the wire), takes no unknown
keys, holds only finite numbers (NaN and infinities are refused, also ``1e999``) and is bounded
in size: :data:`MAX_PAYLOAD_BYTES` for every kind but the obstacle list, which is bounded by
:data:`MAX_OBSTACLES_PAYLOAD_BYTES` and :data:`MAX_OBSTACLES` entries (256 circles alone take
about 20 kB, so the obstacle list cannot fit the 4 kB bound of the other kinds). Wire payloads
are validated strictly: no string-to-number coercion, no floats for integers, no ``true`` for 1.

Positions and velocities are fleet-frame ENU (x east, y north, h up, metres about the shared
geodetic origin), times are mission seconds (architecture: Time contract).

``parse(kind, payload)`` returns the model or raises :class:`BadMessageError` whose ``category``
is one of :data:`PARSE_CATEGORIES` (what drop counters count) and whose text is a one-line
reason naming the field.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, Self, cast

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic_core import ErrorDetails, PydanticCustomError

from companion.bus.auth import SIGNED_KINDS, split_signed
from companion.bus.topics import Kind
from companion.config.obstacles import ObstacleConfig
from companion.errors import CompanionError

SCHEMA_VERSION = 1
MAX_PAYLOAD_BYTES = 4096
MAX_OBSTACLES = 256
MAX_OBSTACLES_PAYLOAD_BYTES = 65536
MAX_POSITION_M = 1.0e7   # 10 000 km from the fleet origin: anything beyond is garbage
MAX_SPEED_M_S = 1.0e3
MAX_TIME_S = 1.0e9       # about 30 years of mission time
MAX_SEQ = 2**63 - 1
MAX_COMMAND_VALUE = 1.0e9
STANDOFF_RADIUS_RANGE_M = (50.0, 5000.0)

PARSE_CATEGORIES = ("bad json", "schema", "non-finite", "oversize", "version")

_WIRE = {"wire": True}

Position = Field(ge=-MAX_POSITION_M, le=MAX_POSITION_M)
Speed = Field(ge=-MAX_SPEED_M_S, le=MAX_SPEED_M_S)
Time = Field(ge=-MAX_TIME_S, le=MAX_TIME_S)
Seq = Field(ge=0, le=MAX_SEQ)
Sysid = Field(ge=1, le=254)


class BadMessageError(CompanionError, ValueError):
    """A payload that is not a valid message. ``category`` is a short fixed key for counting,
    ``reason`` (also ``str(error)``) one line for a log."""

    def __init__(self, category: str, reason: str) -> None:
        super().__init__(reason)
        self.category = category
        self.reason = reason


class BusMessage(BaseModel):
    """Base of every payload: schema version ``v``, no unknown keys, finite floats."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    v: Literal[1] = 1

    @model_validator(mode="after")
    def _version_present(self, info: ValidationInfo) -> Self:
        # An after validator (a "before" one would turn strict JSON validation into strict
        # Python validation, which refuses JSON arrays for tuples).
        if info.context and info.context.get("wire") and "v" not in self.model_fields_set:
            raise PydanticCustomError("schema_version", "missing schema version 'v'")
        return self

    @field_validator("v", mode="before")
    @classmethod
    def _version_exact(cls, value: object) -> object:
        if type(value) is not int or value != SCHEMA_VERSION:
            shown = repr(value)[:20]
            raise PydanticCustomError("schema_version",
                                      "schema version must be {want}, got {got}",
                                      {"want": SCHEMA_VERSION, "got": shown})
        return value

    def to_payload(self) -> bytes:
        """The JSON payload (UTF-8)."""
        return self.model_dump_json().encode()


class VehicleState(BusMessage):
    """One vehicle's state as its companion sees it (``<root>/vehicle/<sysid>/state``)."""

    sysid: int = Sysid
    name: str = Field(min_length=1, max_length=64)
    seq: int = Seq
    t_s: float = Time
    x_m: float = Position
    y_m: float = Position
    h_m: float = Position
    vx_m_s: float = Speed
    vy_m_s: float = Speed
    psi_rad: float = Field(ge=-100.0, le=100.0)
    phase_rad: float | None = Field(None, ge=-100.0, le=100.0)
    range_m: float | None = Field(None, ge=0.0, le=MAX_POSITION_M)
    lifecycle: str = Field(min_length=1, max_length=32)
    fresh: bool


class VehicleStatus(BusMessage):
    """Retained liveness of a vehicle's companion; the last will says ``offline``."""

    sysid: int = Sysid
    state: Literal["online", "offline"]
    t_s: float | None = Field(None, ge=-MAX_TIME_S, le=MAX_TIME_S)


class TargetTrack(BusMessage):
    """The target: position and velocity, or a position-only detection (no velocity)."""

    seq: int = Seq
    t_s: float = Time
    x_m: float = Position
    y_m: float = Position
    vx_m_s: float | None = Field(None, ge=-MAX_SPEED_M_S, le=MAX_SPEED_M_S)
    vy_m_s: float | None = Field(None, ge=-MAX_SPEED_M_S, le=MAX_SPEED_M_S)
    sigma_m: float | None = Field(None, gt=0.0, le=MAX_POSITION_M)

    @model_validator(mode="after")
    def _velocity_pair(self) -> Self:
        if (self.vx_m_s is None) != (self.vy_m_s is None):
            raise ValueError("vx_m_s and vy_m_s come together (both or neither)")
        return self

    @property
    def has_velocity(self) -> bool:
        return self.vx_m_s is not None


FleetName = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")


class ObstacleList(BusMessage):
    """The operator's obstacle set (retained, signed: companion.bus.auth): replaces the
    previous bus set as a whole; the configured obstacles stay (the service merges them).
    ``fleet``, ``seq`` and ``t_s`` let a receiver refuse a set of another fleet, a replayed or
    older one, and one older than ``bus.obstacles_max_age_s``."""

    fleet: str = FleetName
    seq: int = Seq
    t_s: float = Time
    obstacles: list[ObstacleConfig] = Field(max_length=MAX_OBSTACLES)

    @model_validator(mode="after")
    def _finite_and_unique(self) -> Self:
        ids: set[str] = set()
        for i, ob in enumerate(self.obstacles):
            if len(ob.id) > 64:
                raise ValueError(f"obstacles.{i}.id: longer than 64 characters")
            if ob.id in ids:
                raise ValueError(f"obstacles.{i}.id: duplicate id {ob.id[:64]!r}")
            ids.add(ob.id)
            numbers: list[float] = [*ob.velocity_m_s]
            for pts in (ob.points_m, ob.points_deg):
                for p in pts or ():
                    numbers.extend(p)
            for c in (ob.center_m, ob.center_deg):
                if c is not None:
                    numbers.extend(c)
            if ob.radius_m is not None:
                numbers.append(ob.radius_m)
            if not all(math.isfinite(x) for x in numbers):
                raise PydanticCustomError("finite_number",
                                          "obstacles.{i}: input should be a finite number",
                                          {"i": i})
        return self


Address = Annotated[int, Field(ge=1, le=254)] | Literal["fleet"]
VEHICLE_COMMANDS = ("hold", "resume", "engage")
"""Commands addressed to one vehicle (its sysid) or to ``"fleet"``; the others set fleet-wide
guidance parameters and must be addressed to ``"fleet"`` (the spacing needs them equal)."""


class OperatorCommand(BusMessage):
    """An operator command (``<root>/cmd``, signed: companion.bus.auth) for ``to``: a
    vehicle's sysid or ``"fleet"``. hold, resume, engage (no value), set standoff radius
    (metres, 50..5000) or set orbit sense (+1 counter-clockwise, -1 clockwise, seen from
    above), both for the fleet only."""

    fleet: str = FleetName
    to: Address
    seq: int = Seq
    t_s: float = Time
    cmd: Literal["hold", "resume", "engage", "set_standoff_radius", "set_orbit_sense"]
    value: float | int | None = Field(None, ge=-MAX_COMMAND_VALUE, le=MAX_COMMAND_VALUE)
    """Bounded on the wire: a 400-digit integer cannot become a float (OverflowError)."""

    @model_validator(mode="after")
    def _value(self) -> Self:
        value = self.value
        if self.cmd in VEHICLE_COMMANDS:
            if value is not None:
                raise ValueError(f"value: {self.cmd} takes no value")
            return self
        if self.to != "fleet":
            raise ValueError(f"to: {self.cmd} sets a fleet-wide parameter: address it to "
                             "'fleet', not one vehicle")
        if value is None or isinstance(value, bool):
            raise ValueError(f"value: {self.cmd} needs a number")
        if self.cmd == "set_standoff_radius":
            lo, hi = STANDOFF_RADIUS_RANGE_M
            if not lo <= float(value) <= hi:
                raise ValueError(f"value: standoff radius must be in {lo:g}..{hi:g} m")
        elif value not in (-1, 1):
            raise ValueError("value: orbit sense must be -1 or +1")
        else:
            object.__setattr__(self, "value", int(value))
        return self


Message = VehicleState | VehicleStatus | TargetTrack | ObstacleList | OperatorCommand

MODELS: dict[Kind, type[BusMessage]] = {
    "state": VehicleState,
    "status": VehicleStatus,
    "target": TargetTrack,
    "obstacles": ObstacleList,
    "cmd": OperatorCommand,
}


def max_payload_bytes(kind: Kind) -> int:
    return MAX_OBSTACLES_PAYLOAD_BYTES if kind == "obstacles" else MAX_PAYLOAD_BYTES


def _one_line(text: str, limit: int = 200) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _describe(error: ErrorDetails) -> str:
    """``field.path: message`` (model-level errors name their field in the message)."""
    msg = error["msg"].removeprefix("Value error, ")
    loc = ".".join(str(p) for p in error["loc"])
    return f"{loc}: {msg}" if loc else msg


def _explain(kind: Kind, exc: ValidationError) -> BadMessageError:
    errors = exc.errors(include_url=False, include_input=False)
    for e in errors:
        if e["type"] == "json_invalid":
            return BadMessageError("bad json", _one_line(f"{kind}: {e['msg']}"))
    for e in errors:
        if e["type"] == "schema_version" or (e["loc"] == ("v",)):
            return BadMessageError("version", _one_line(f"{kind}: {e['msg']}"))
    for e in errors:
        if e["type"] == "finite_number":
            return BadMessageError("non-finite", _one_line(f"{kind}: {_describe(e)}"))
    e = errors[0]
    if e["type"] == "model_type" and not e["loc"]:
        return BadMessageError("schema", f"{kind}: payload is not a JSON object")
    more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
    return BadMessageError("schema", _one_line(f"{kind}: {_describe(e)}{more}"))


def parse(kind: Kind, payload: bytes | bytearray) -> Message:
    """Validate a wire payload of ``kind``; raises :class:`BadMessageError` with a reason.
    A signed kind's ``mac`` member is cut off first (its check is the Inbox's, which has
    the key): this validates the format only."""
    if not isinstance(payload, bytes | bytearray):
        raise BadMessageError("schema", f"{kind}: payload is {type(payload).__name__}, "
                                        "not bytes")
    limit = max_payload_bytes(kind)
    if len(payload) > limit:
        raise BadMessageError("oversize", f"{kind}: payload of {len(payload)} bytes exceeds "
                                          f"{limit}")
    if kind in SIGNED_KINDS:
        signed = split_signed(bytes(payload))
        if signed is not None:
            payload = signed[0]
    model = MODELS[kind]
    try:
        return cast(Message, model.model_validate_json(payload, strict=True, context=_WIRE))
    except ValidationError as exc:
        raise _explain(kind, exc) from None
    except (ValueError, TypeError, ArithmeticError, RecursionError) as exc:  # never else
        raise BadMessageError("schema", _one_line(f"{kind}: {exc}")) from None
