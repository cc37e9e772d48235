"""Guidance parameters, with the paper's numbers as a named preset.

Every number of the paper (K_r, K_v, Q_sink, Q_source, standoff radius, speed, turn-rate limit,
spacing) is a field here. What each one *means in this implementation* is stated on the field:
the paper gives only its numbers, so the readings follow docs/guidance.md section 2.7
(the reading that reproduces the paper's "120 +- 20 degrees by 500 s").

Units are in the names (SI; angles in radians). ``GuidanceParams`` is a frozen dataclass with
no I/O: the user-facing schema that builds it (with readable errors) lives in
``companion.config``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

SourceMode = Literal["paper", "safe"]
PhaseLaw = Literal["auto", "ring", "chain"]
Formulation = Literal["A", "B"]
PhaseController = Literal["p", "pi"]
PresetName = Literal["paper", "companion-20hz", "phase-pi"]


@dataclass(frozen=True)
class SeparationParams:
    """Other fleet members as short-range potential-flow sources (off in the paper preset).

    A member j at distance d pushes vehicle i away with speed
    ``strength_m_s * radius_m / d`` along (p_i - p_j)/d, weighted by a cosine window that is 1
    within ``window_on_m`` of the radius and 0 beyond ``window_off_m``.
    """

    enabled: bool = False
    radius_m: float = 60.0
    """Radius of the keep-out disc about each member (m)."""
    strength_m_s: float = 20.4
    """Source speed at ``radius_m`` (m/s)."""
    window_on_m: float = 0.0
    """Full weight up to this distance beyond ``radius_m`` (m)."""
    window_off_m: float = 100.0
    """No influence beyond this distance beyond ``radius_m`` (m)."""


@dataclass(frozen=True)
class GuidanceParams:
    """Parameters of the combined guidance (guidance.md section 6).

    Symbols in brackets are those of the maths notes and of the paper.
    """

    standoff_radius_m: float = 300.0
    """[r_d] Loiter (standoff) circle radius about the target (m). Paper: 300 m."""
    orbit_sense: int = 1
    """[lambda] +1 counter-clockwise in ENU (seen from above), -1 clockwise."""
    field_speed_m_s: float = 20.0
    """[v0 = Q_sink] Speed of the Lyapunov field relative to the target (m/s); the paper's
    Q_sink = 20 read as the magnitude of the field that replaces the sink, which is also its
    commanded UAV speed of 20 m/s."""
    airspeed_min_m_s: float = 10.0
    """[v_min] Lower airspeed bound (m/s). Formulation A needs v0 - |v_t - W| >= v_min."""
    airspeed_max_m_s: float = 30.0
    """[v_max] Upper airspeed bound (m/s). Formulation A needs v0 + |v_t - W| <= v_max."""
    turn_rate_max_rad_s: float = 0.2
    """[omega_max] Heading-rate limit (rad/s). Paper: 0.2 rad/s."""
    climb_rate_max_m_s: float = 5.0
    """[hdot_max] Climb/sink-rate limit of the altitude channel (m/s); not in the paper."""
    heading_gain_1_s: float = 20.0
    """[K_psi = K_r] Proportional gain on heading error (1/s), added to the feed-forward and
    saturated at omega_max. The paper's K_r = 20 read as this gain; it needs a guidance step
    dt <= 0.05 s (Euler, K dt < 1). At a 10-20 Hz companion loop use about 1/s."""
    altitude_gain_1_s: float = 0.5
    """[K_h] Proportional gain of the altitude channel (1/s); not in the paper."""
    phase_gain_1_s: float = 0.005
    """[K_v] Phase-keeping gain (1/s): speed demand v_i = v0 + K_v r_d e_i, with e_i the phase
    error in radians. Paper: 0.005; ring-law time constant 2/(3 K_v) = 133 s for 3 vehicles."""
    phase_spacing_rad: float | None = None
    """[Delta theta_d] Desired spacing between neighbours (rad). None = auto, 2 pi / (number of
    live vehicles), so that the others re-space when one drops out. Paper: 120 degrees."""
    phase_law: PhaseLaw = "auto"
    """"ring" gap-balancing (even spacing, any n), "chain" leader-follower in vehicle order
    (e_1 = 0, e_i = wrap(theta_{i-1} - theta_i - spacing)), or "auto": ring when the spacing
    is 2 pi / n, chain otherwise (for example two vehicles at 90 degrees)."""
    formulation: Formulation = "A"
    """How the moving target and the wind enter (guidance.md 1.4). "A": velocity addition,
    g = v_t + v_i f_hat, with the airspeed |g - W| varying around the orbit (10-30 m/s here) and
    phase kept by the speed demand v_i. "B": constant airspeed (the aircraft's cruise speed
    ``field_speed_m_s``; for command paths without an airspeed channel): the air velocity is
    steered so that the relative velocity points along f_hat (eq. 1.8), and phase is kept by
    each vehicle's orbit radius instead (as Paparazzi's distributed circular formation does),
    about the rate-matched orbit where ``orbit_shift_gain`` > 0 (guidance.md 8.4)."""
    radius_phase_max_m: float = 45.0
    """Formulation B: the largest change of a vehicle's orbit radius for phase keeping (m)."""
    radius_phase_gain_1_s: float = 0.005
    """[K_v of formulation B] Phase gain of the radius law (1/s): v0 / r_i = v0 / r_d + K e_i.
    Its own key, not ``phase_gain_1_s``. 0.005 in paper: on the circle about the target 0.02
    ripples the range by the whole +-45 m (paper criteria failed on a 3 m/s target). 0.02 in
    companion-20hz and phase-pi, whose rate-matched orbit (``orbit_shift_gain``) swings the
    range by +- r_d q anyway: there 0.005 left gap errors of 9-28 deg over the last 100 s of
    01, 02 and 06 (guidance.md 8.4)."""
    orbit_shift_gain: float = 0.0
    """[g] Formulation B, the rate-matched orbit (guidance.md 8.4): the field's circle is
    centred ``g r_d q (1 + orbit_shift_q2 q^2) / kappa`` from the target towards the orbit's
    fast side (i lambda (v_t - W) / |v_t - W|), q = |v_t - W| / v0, so that the range is
    short where the constant airspeed makes the relative speed slow and long where it makes
    it fast: the angular rate about the target, and so the gaps, stay even. 0 = the circle
    about the target (the paper preset: the law of 8.3); 1 in companion-20hz and phase-pi. The
    range then swings +- about r_d q (125 m at q = 0.5): the price of equal gaps at constant
    airspeed (8.4)."""
    orbit_shift_q2: float = -0.25
    """[g_2] Rate-matched orbit: second-order correction of the shift, g (1 + g_2 q^2)."""
    orbit_shape_q2: float = -0.5
    """[a_2] Rate-matched orbit: its radius about the shifted centre is
    r_i (1 + a_2 q^2 cos 2 alpha') / kappa, alpha' the angle from the direction of v_t - W and
    kappa = 1 - a_2 q^2 (which puts the nearest and farthest points equally far from r_d)."""
    orbit_shift_ratio_max: float = 0.6
    """[q_max] Rate-matched orbit: q is clipped to this (|v_t - W| / v0 beyond 0.5 leaves gap
    errors above 10 degrees anyway; guidance.md 8.4)."""
    phase_controller: PhaseController = "p"
    """"p": the paper's law (1.10), v_i = clip(v0 + K_v r_d e_i, v_min, v_max). "pi"
    (formulation A only; guidance.md 12): a saturated PI rate demand with the ring gain
    normalised by n, integral anti-windup and resets, the speed demand clipped to what the
    airspeed envelope allows at each point of the orbit, and the orbit radius for the rest
    while the phase is off. K_p is ``phase_gain_1_s``."""
    phase_integral_gain_1_s2: float = 1.0e-4
    """[K_I] "pi": integral gain (1/s^2); K_p^2 / 4 is critically damped for K_p = 0.02."""
    phase_integral_max_rad_s: float = 0.003
    """[xi_max] "pi": clamp of the integral term (rad/s of orbit rate)."""
    phase_integral_zone_rad: float = math.radians(5.0)
    """[e_int] "pi": the integral runs only while |e_i| is within this (rad). 15 deg let the
    join's transient load xi: eight vehicles then overshot to 6 deg and settled at 367 s."""
    phase_integral_range_zone_m: float = 20.0
    """[dr_int] "pi": ... and while the range is within this of the vehicle's orbit (m)."""
    phase_rate_max_rad_s: float = 0.03
    """[U] "pi": saturation of the orbit-rate correction (rad/s); (v_max - v0) / r_d = 0.033."""
    phase_reset_gap_s: float = 1.0
    """"pi": a vehicle step longer than this (hold, takeover, restart) resets the integrals."""
    speed_margin_m_s: float = 0.5
    """[m] "pi": the speed demand keeps the airspeed this far inside [v_min, v_max] (m/s)."""
    radius_assist_max_m: float = 30.0
    """[dr] "pi": largest orbit-radius change for the rate the speed channel cannot give (m);
    0 = speed channel only."""
    radius_assist_phase_off_rad: float = math.radians(8.0)
    """"pi": radius assist off while |e_i| is below this (rad). Above the 5 deg criterion, so
    that the orbit is back at r_d (the field converges in r_d / v0 = 15 s) by the time the
    phase is within it: with 3 deg five vehicles over MAVLink ended their join 2.1 m off."""
    radius_assist_phase_on_rad: float = math.radians(15.0)
    """"pi": radius assist fully on above this |e_i| (rad)."""
    radius_assist_rate_m_s: float = 2.0
    """"pi": slew limit of the assisted radius (m/s)."""
    source_strength_m_s: float = 20.4
    """[Q_source] Source speed at an obstacle's inflated boundary (m/s): a circle of inflated
    radius a induces Q a / d at distance d from its centre. Paper: 20.4 (= 1.02 Q_sink)."""
    source_mode: SourceMode = "paper"
    """"paper": every obstacle uses Q_source. "safe": Q_j = safe_source_gain *
    (max v_i + |v_t - V_oj| + |W|), which keeps the boundary impenetrable in the ground frame
    for moving targets and obstacles (guidance.md 3.2), at the cost of larger detours."""
    safe_source_gain: float = 1.02
    """[k_Q] Multiplier of the closing speed in "safe" source mode."""
    inflation_margin_m: float = 50.0
    """[m] Obstacles are inflated by this margin (m); default 0.5 R_min = 0.5 v0/omega_max."""
    window_on_m: float = 300.0
    """[s_on] Full source weight within this distance of the inflated boundary (m); 3 R_min."""
    window_off_m: float = 600.0
    """[s_off] No source influence beyond this distance of the inflated boundary (m); 6 R_min.
    Steps skip obstacles beyond it, which is what makes large scenes cheap."""
    vortex_gain: float = 0.0
    """[k_Gamma] Anti-stagnation vortex, as a fraction of Q_j at the inflated boundary; its
    sense follows the obstacle-free demand and is latched while the obstacle is in the
    window. 0 in the paper preset; 0.3-0.5 for robustness."""
    stagnation_ratio: float = 0.05
    """If |desired air velocity| < ratio * commanded airspeed, keep the previous desired
    heading (stagnation guard, guidance.md 3.3.3)."""
    target_guard_radius_m: float = 1.0
    """Within this range of the target the field is undefined: keep the previous heading."""
    feedforward: bool = True
    """Add the desired-heading rate as feed-forward to the heading loop: analytic (eq. 1.7)
    with no obstacle active, a wrap-aware finite difference otherwise."""
    separation: SeparationParams = field(default_factory=SeparationParams)
    safety_filter: bool = False
    """Last-line, turn-radius-aware filter on the heading demand (guidance.md 13): when no
    escape turn from the state the nominal command reaches after ``safety_reaction_s`` keeps
    out of every inflated obstacle over ``safety_horizon_s``, fly the escape turn that does.
    Off in the paper preset."""
    safety_horizon_s: float = 40.0
    """[T_h] How far ahead an escape manoeuvre is checked (s); >= 2 pi / omega_max + a few s
    (a full reversal at 0.2 rad/s is 31 s)."""
    safety_straight_s: float = 10.0
    """[T_s] An escape is checked until this long after its turn ends (s): long enough to
    leave the obstacle, short enough that a straight line across a cluttered scene does not
    count against it (the vehicle can turn again after it)."""
    safety_sample_s: float = 1.0
    """[dt_h] Sample spacing along a predicted escape (s); the relative distance flown in it
    must stay below twice the inflation margin (30 + 15 m/s x 1 s = 45 m < 100 m here)."""
    safety_reaction_s: float = 1.0
    """[T_r] The nominal command is held this long before an escape is checked (s): the
    filter acts before the last escape is lost, not after."""
    safety_check_period_s: float = 0.25
    """[T_c] A vehicle with no escape latched is checked at most this often (s; 0 = every step).
    Below T_r, so an escape still exists when the next check runs; it cuts the filter's cost
    (3-4x the step, every step) by the steps per period. A latched vehicle is checked every step."""
    safety_buffer_m: float = 5.0
    """[b] Clearance from the inflated boundary an escape must keep (m)."""
    safety_release_m: float = 20.0
    """[b_rel] Hysteresis: an override ends once the nominal command keeps an escape this much
    beyond ``safety_buffer_m`` (m)."""
    orbit_speed_adapt: bool = False
    """Formulation A, when the orbit is infeasible with v0 (|v_t - W| > v_max - v0 or
    v0 - |v_t - W| < v_min): fly the field speed v0' nearest v0 that the airspeed limits allow,
    or (v_min + v_max) / 2 when none does (guidance.md 13.3). Off in the paper preset (which
    reports the infeasibility but flies v0)."""
    separation_min_m: float = 50.0
    """[d_sep] The minimum distance between fleet members (m) that the non-paper presets keep
    (their ``separation`` keep-out radius) and that the suite's tight verdict requires."""

    def __post_init__(self) -> None:
        problems: list[str] = []
        if not self.standoff_radius_m > 0:
            problems.append("standoff_radius_m must be > 0")
        if self.orbit_sense not in (1, -1):
            problems.append("orbit_sense must be +1 or -1")
        if not 0 <= self.airspeed_min_m_s <= self.airspeed_max_m_s:
            problems.append("need 0 <= airspeed_min_m_s <= airspeed_max_m_s")
        if not self.field_speed_m_s > 0:
            problems.append("field_speed_m_s must be > 0")
        for name in ("turn_rate_max_rad_s", "climb_rate_max_m_s"):
            if not getattr(self, name) > 0:
                problems.append(f"{name} must be > 0")
        for name in ("heading_gain_1_s", "altitude_gain_1_s", "phase_gain_1_s",
                     "radius_phase_gain_1_s",
                     "source_strength_m_s", "safe_source_gain", "inflation_margin_m",
                     "vortex_gain", "stagnation_ratio", "target_guard_radius_m"):
            if not getattr(self, name) >= 0:
                problems.append(f"{name} must be >= 0")
        if not 0 <= self.window_on_m < self.window_off_m:
            problems.append("need 0 <= window_on_m < window_off_m")
        if self.formulation not in ("A", "B"):
            problems.append("formulation must be A or B")
        if self.phase_controller not in ("p", "pi"):
            problems.append("phase_controller must be p or pi")
        for name in ("phase_integral_gain_1_s2", "phase_integral_max_rad_s",
                     "phase_integral_zone_rad", "phase_integral_range_zone_m",
                     "phase_rate_max_rad_s", "phase_reset_gap_s", "speed_margin_m_s",
                     "radius_assist_max_m", "radius_assist_phase_off_rad",
                     "radius_assist_rate_m_s"):
            if not getattr(self, name) >= 0:
                problems.append(f"{name} must be >= 0")
        if not self.radius_assist_phase_on_rad > self.radius_assist_phase_off_rad:
            problems.append("need radius_assist_phase_on_rad > radius_assist_phase_off_rad")
        if not self.radius_assist_max_m < self.standoff_radius_m:
            problems.append("need radius_assist_max_m < standoff_radius_m")
        if not self.orbit_shift_gain >= 0:
            problems.append("orbit_shift_gain must be >= 0")
        if not 0 <= self.orbit_shift_ratio_max < 1:
            problems.append("need 0 <= orbit_shift_ratio_max < 1")
        q2_max = self.orbit_shift_ratio_max ** 2
        if not (abs(self.orbit_shape_q2) * q2_max < 1 and self.orbit_shift_q2 * q2_max > -1):
            problems.append("need |orbit_shape_q2| q_max^2 < 1 and orbit_shift_q2 q_max^2 > -1")
        if not 0 <= self.radius_phase_max_m < self.standoff_radius_m:
            problems.append("need 0 <= radius_phase_max_m < standoff_radius_m")
        if self.phase_spacing_rad is not None and not 0 < self.phase_spacing_rad <= 2 * math.pi:
            problems.append("phase_spacing_rad must be in (0, 2 pi] or None (auto)")
        for name in ("safety_horizon_s", "safety_sample_s"):
            if not getattr(self, name) > 0:
                problems.append(f"{name} must be > 0")
        if not 0 <= self.safety_check_period_s < max(self.safety_reaction_s, 1e-9):
            problems.append("need 0 <= safety_check_period_s < safety_reaction_s")
        for name in ("safety_reaction_s", "safety_buffer_m", "safety_release_m",
                     "safety_straight_s",
                     "separation_min_m"):
            if not getattr(self, name) >= 0:
                problems.append(f"{name} must be >= 0")
        if self.safety_sample_s > self.safety_horizon_s:
            problems.append("need safety_sample_s <= safety_horizon_s")
        sep = self.separation
        if not (sep.radius_m >= 0 and sep.strength_m_s >= 0
                and 0 <= sep.window_on_m < sep.window_off_m):
            problems.append("separation: need radius_m, strength_m_s >= 0 and "
                            "0 <= window_on_m < window_off_m")
        if problems:
            raise ValueError("; ".join(problems))

    def with_changes(self, **changes: object) -> GuidanceParams:
        """A copy with some fields replaced (validated again)."""
        return replace(self, **changes)  # type: ignore[arg-type]

    @property
    def min_turn_radius_m(self) -> float:
        """R_min = v0 / omega_max (m): the scale of obstacle margins and windows."""
        return self.field_speed_m_s / self.turn_rate_max_rad_s


PAPER = GuidanceParams()
"""The paper's numbers: r_d 300 m, v0 = Q_sink 20 m/s, omega_max 0.2 rad/s, K_r 20, K_v 0.005,
Q_source 20.4, spacing auto (120 degrees for three), airspeed 10-30 m/s. For a guidance step of
0.02 s (the simulator's default)."""

COMPANION_20HZ = replace(
    PAPER, heading_gain_1_s=1.0, source_mode="safe", safety_filter=True, orbit_speed_adapt=True,
    orbit_shift_gain=1.0, radius_phase_gain_1_s=0.02,
    separation=SeparationParams(enabled=True, radius_m=PAPER.separation_min_m,
                                window_off_m=PAPER.separation_min_m))
"""What the companion flies: the paper's numbers for a 10-20 Hz loop, K_psi = 1/s with
feed-forward (K_r = 20 needs dt <= 0.05 s; guidance.md 1.5), and obstacle sources sized to
the closing speed ("safe", guidance.md 3.2); the safety filter, the orbit speed adapted to an
infeasible orbit and fleet separation (sources about each member with the keep-out radius
``separation_min_m`` = 50 m, window 50 m; guidance.md 13); in formulation B (a path with no
airspeed channel) the rate-matched orbit with the radius gain 0.02 (guidance.md 8.4). With
the paper's Q_source = 20.4 the target's 10 m/s can carry a vehicle through a boundary: the
paper scenario with the fleet starting 5-18 s late (as over MAVLink, while the companion reads
parameters and pre-streams) crossed wall_b in 5 of 16 runs; with "safe" sources in none
(clearance >= 100 m, phase 112-132 deg)."""

PHASE_PI = replace(COMPANION_20HZ, phase_controller="pi", phase_gain_1_s=0.02)
"""guidance.md 12: ``companion-20hz`` with the "pi" phase controller: K_p 0.02 1/s
(slowest phase mode, ring gain normalised by n), K_I 1e-4 1/s^2 with anti-windup and resets,
the speed demand kept feasible around the orbit, and up to 30 m of orbit radius while the
phase is more than 3-8 deg off. Feed-forward by finite difference of the desired heading."""

PRESETS: dict[PresetName, GuidanceParams] = {"paper": PAPER, "companion-20hz": COMPANION_20HZ,
                                      "phase-pi": PHASE_PI}

DEFAULT_PRESET: PresetName = "phase-pi"
"""The preset of a config whose guidance: section names none (guidance.md 12)."""

LOOP_PRESETS: tuple[PresetName, ...] = ("companion-20hz", "phase-pi")
"""The presets made for a 10-20 Hz companion loop; ``paper`` needs a 0.02 s step (K_r = 20)."""
