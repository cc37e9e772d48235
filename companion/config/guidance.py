"""Guidance parameters in a config: a named preset plus overrides.

Example (YAML)::

    guidance:
      preset: phase-pi           # the default; or paper, companion-20hz
      standoff_radius_m: 300
      phase_spacing_deg: auto    # 360 / live vehicles
      orbit_sense: ccw           # ccw (+1) or cw (-1), seen from above
"""

from __future__ import annotations

import math
from dataclasses import fields, replace
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from companion.guidance.params import (
    DEFAULT_PRESET,
    PRESETS,
    GuidanceParams,
    PresetName,
    SeparationParams,
)


class SeparationConfig(BaseModel):
    """Other fleet members as short-range sources (see SeparationParams)."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = False
    radius_m: float = Field(60.0, ge=0)
    strength_m_s: float = Field(20.4, ge=0)
    window_on_m: float = Field(0.0, ge=0)
    window_off_m: float = Field(100.0, gt=0)


class GuidanceConfig(BaseModel):
    """A preset by name with any of its fields overridden (None = the preset's value)."""

    model_config = ConfigDict(extra="forbid")

    preset: PresetName = Field(
        DEFAULT_PRESET, description="The named parameter set the other keys override: "
                                    "phase-pi (the default: heading gain 1/s, safe obstacle "
                                    "sources and a saturated PI phase law using the speed and "
                                    "orbit-radius channels, for a 10-20 Hz loop), paper (the "
                                    "paper's numbers and law, for a 0.02 s guidance step) or "
                                    "companion-20hz (the paper's phase law with heading gain "
                                    "1/s and safe obstacle sources).")
    standoff_radius_m: float | None = Field(None, gt=0)
    orbit_sense: Literal["ccw", "cw", 1, -1] | None = Field(
        None, description="[lambda] Direction of the orbit, seen from above: ccw "
                          "(counter-clockwise, +1) or cw (clockwise, -1).")
    field_speed_m_s: float | None = Field(None, gt=0)
    airspeed_min_m_s: float | None = Field(None, ge=0)
    airspeed_max_m_s: float | None = Field(None, gt=0)
    turn_rate_max_rad_s: float | None = Field(None, gt=0)
    climb_rate_max_m_s: float | None = Field(None, gt=0)
    heading_gain_1_s: float | None = Field(None, ge=0)
    altitude_gain_1_s: float | None = Field(None, ge=0)
    phase_gain_1_s: float | None = Field(None, ge=0)
    phase_spacing_deg: Literal["auto"] | float | None = Field(
        None, description="[Delta theta_d] Desired spacing between neighbours on the circle "
                          "(degrees). auto = 360 / (number of live vehicles), so that the "
                          "others re-space when one drops out. Paper: 120 degrees.")
    phase_law: Literal["auto", "ring", "chain"] | None = None
    formulation: Literal["A", "B"] | None = None
    radius_phase_max_m: float | None = Field(None, ge=0)
    radius_phase_gain_1_s: float | None = Field(None, ge=0)
    orbit_shift_gain: float | None = Field(
        None, ge=0, description="Formulation B: the rate-matched orbit's shift of the circle "
                                "towards the orbit's fast side, as a fraction of r_d |v_t - W| "
                                "/ v0 (guidance.md 8.4): 1 in companion-20hz and phase-pi, 0 "
                                "(the circle about the target) in paper.")
    phase_controller: Literal["p", "pi"] | None = None
    phase_integral_gain_1_s2: float | None = Field(None, ge=0)
    phase_integral_max_rad_s: float | None = Field(None, ge=0)
    phase_rate_max_rad_s: float | None = Field(None, ge=0)
    phase_reset_gap_s: float | None = Field(None, ge=0)
    speed_margin_m_s: float | None = Field(None, ge=0)
    radius_assist_max_m: float | None = Field(None, ge=0)
    radius_assist_rate_m_s: float | None = Field(None, ge=0)
    source_strength_m_s: float | None = Field(None, ge=0)
    source_mode: Literal["paper", "safe"] | None = None
    safe_source_gain: float | None = Field(None, ge=0)
    inflation_margin_m: float | None = Field(None, ge=0)
    window_on_m: float | None = Field(None, ge=0)
    window_off_m: float | None = Field(None, gt=0)
    vortex_gain: float | None = Field(None, ge=0)
    stagnation_ratio: float | None = Field(None, ge=0)
    target_guard_radius_m: float | None = Field(None, ge=0)
    feedforward: bool | None = None
    separation: SeparationConfig | None = Field(
        None, description="Other fleet members as short-range potential-flow sources (off "
                          "in paper; on in companion-20hz and phase-pi with radius_m = "
                          "separation_min_m and window_off_m 50). The keys given replace the "
                          "preset's; the others stay.")
    safety_filter: bool | None = Field(
        None, description="The last-line safety filter on the heading demand (guidance.md "
                          "13): off in paper, on in companion-20hz and phase-pi.")
    safety_horizon_s: float | None = Field(None, gt=0)
    safety_straight_s: float | None = Field(None, ge=0)
    safety_sample_s: float | None = Field(None, gt=0)
    safety_reaction_s: float | None = Field(None, ge=0)
    safety_check_period_s: float | None = Field(None, ge=0)
    safety_buffer_m: float | None = Field(None, ge=0)
    safety_release_m: float | None = Field(None, ge=0)
    orbit_speed_adapt: bool | None = Field(
        None, description="Formulation A: fly the field speed the airspeed limits allow when "
                          "the orbit is infeasible with field_speed_m_s (guidance.md 13.3); "
                          "off in paper.")
    separation_min_m: float | None = Field(
        None, ge=0, description="[d_sep] Minimum distance between fleet members (m) that the "
                                "suite's tight verdict requires; 50.")

    @model_validator(mode="after")
    def _consistent(self) -> GuidanceConfig:
        self.to_params()  # raises ValueError with the core's own reasons
        return self

    def to_params(self) -> GuidanceParams:
        base = PRESETS[self.preset]
        changes: dict[str, object] = {}
        names = {f.name for f in fields(GuidanceParams)}
        for key, value in self:
            if value is None or key not in names or key in ("orbit_sense", "separation"):
                continue
            changes[key] = value
        if self.orbit_sense is not None:
            changes["orbit_sense"] = {"ccw": 1, "cw": -1, 1: 1, -1: -1}[self.orbit_sense]
        if self.phase_spacing_deg is not None:
            changes["phase_spacing_rad"] = (None if self.phase_spacing_deg == "auto"
                                            else math.radians(float(self.phase_spacing_deg)))
        if self.separation is not None:
            changes["separation"] = SeparationParams(**{
                **vars(base.separation), **self.separation.model_dump(exclude_unset=True)})
        return replace(base, **changes)  # type: ignore[arg-type]
