"""The MAVLink standard modes protocol from the companion's side, as pure logic.

A vehicle lists its modes in AVAILABLE_MODES (435) messages, one per mode, when asked with
MAV_CMD_REQUEST_MESSAGE(435, 0 = all); each carries ``number_modes`` and its 1-based
``mode_index``, so the set is complete once every index 1..number_modes arrived.
AVAILABLE_MODES_MONITOR (437) carries a sequence number that changes when the list changes
(PX4: an external mode registered): then the list must be requested again.
"""

from __future__ import annotations

from dataclasses import dataclass, field

MSG_ID_AVAILABLE_MODES = 435
MSG_ID_CURRENT_MODE = 436
MSG_ID_AVAILABLE_MODES_MONITOR = 437
REQUEST_ALL_MODES = 0
STANDARD_MODE_NON_STANDARD = 0
MODE_PROPERTY_ADVANCED = 1
MODE_PROPERTY_NOT_USER_SELECTABLE = 2


@dataclass(frozen=True)
class AvailableMode:
    """One AVAILABLE_MODES entry."""

    index: int
    standard_mode: int
    custom_mode: int
    properties: int
    name: str
    """Empty for a standard mode (the standard mode names it)."""

    @property
    def selectable(self) -> bool:
        return not self.properties & MODE_PROPERTY_NOT_USER_SELECTABLE


@dataclass
class ModeDiscovery:
    """Collects one vehicle's AVAILABLE_MODES; tells when the list is complete."""

    number_modes: int | None = None
    modes: dict[int, AvailableMode] = field(default_factory=dict)
    monitor_seq: int | None = None

    def on_available_modes(self, number_modes: int, mode_index: int, standard_mode: int,
                           custom_mode: int, properties: int, mode_name: str | bytes) -> None:
        if isinstance(mode_name, bytes):
            mode_name = mode_name.split(b"\0", 1)[0].decode("utf-8", "replace")
        if number_modes < 1 or not 1 <= mode_index <= number_modes:
            return  # malformed: ignored
        if self.number_modes is not None and number_modes != self.number_modes:
            self.modes.clear()  # the list changed size under us: start again
        self.number_modes = number_modes
        self.modes[mode_index] = AvailableMode(mode_index, int(standard_mode), int(custom_mode),
                                               int(properties), mode_name.rstrip("\0"))

    def on_monitor(self, seq: int) -> bool:
        """AVAILABLE_MODES_MONITOR: True when the list changed and must be requested again."""
        changed = self.monitor_seq is not None and seq != self.monitor_seq
        self.monitor_seq = seq
        if changed:
            self.number_modes = None
            self.modes.clear()
        return changed

    @property
    def complete(self) -> bool:
        return self.number_modes is not None and len(self.modes) == self.number_modes

    def by_name(self, name: str) -> AvailableMode | None:
        """The mode of this name (case and spaces/underscores ignored), if listed."""
        key = _key(name)
        for mode in self.ordered():
            if mode.name and _key(mode.name) == key:
                return mode
        return None

    def by_standard_mode(self, standard_mode: int) -> AvailableMode | None:
        if standard_mode == STANDARD_MODE_NON_STANDARD:
            return None
        for mode in self.ordered():
            if mode.standard_mode == standard_mode:
                return mode
        return None

    def ordered(self) -> list[AvailableMode]:
        return [self.modes[i] for i in sorted(self.modes)]

    def summary(self) -> list[str]:
        """``name=custom_mode`` for the log (standard modes as ``std<N>``)."""
        return [f"{m.name or f'std{m.standard_mode}'}={m.custom_mode}" for m in self.ordered()]


def _key(name: str) -> str:
    return name.replace("_", "").replace(" ", "").lower()
