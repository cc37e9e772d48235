# Suite scenario (docs/guidance.md sections 12 and 13): an orbit the airspeed limits cannot fly.
#
# Common to the suite: r_d 300 m, v0 20 m/s, airspeed 10-30 m/s, 0.2 rad/s, guidance at 20 Hz
# (guidance_period_s 0.05, the companion's loop) over a 0.025 s kinematic step. No preset is
# named: `sim suite configs/suite --out OUT` flies each file with the presets it is given.
#
# 02_wind_north with the paper's 10 m/s target: wind 8 m/s from the north, target 10 m/s north,
# so |v_t - W| = 18 m/s. Formulation A needs |v_t - W| <= v_max - v0 = 10 and
# v0 - |v_t - W| >= v_min = 10; no field speed v0' satisfies both (v_min + 18 = 28 > 12 =
# v_max - 18), so the guidance reports "orbit-none" from the first step and flies the
# envelope's middle, v0' = (v_min + v_max) / 2 = 20 m/s, the best achievable: the airspeed
# clips at 10 and 30 m/s on either side of the orbit and the range ripples.
#
# Expected (checked by sim suite, the "expect" column; the row passes when these hold):
# infeasibility reported at t = 0 with reason orbit-none, field speed 20 m/s, every vehicle
# at least 50 m from the others and the tight verdict FAIL (the range ripple exceeds 2 m).
# Measured (sim suite, this branch): range error over the tight window 58.4 m with phase-pi
# (final gaps 98/104/158 deg), 93.3 m with companion-20hz (77/99/184 deg); min separation
# 102 m and 86 m. The bound below, 100 m, holds for both.
name: suite-degraded-wind-north
duration_s: 600
dt_s: 0.025
guidance_period_s: 0.05
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
wind_m_s: [0, -8]
target:
  start_m: [-400, 0]
  velocity_m_s: [0, 10]
vehicles:
  - {name: uav1, start: {x_m: -50, y_m: -606, heading: field}, altitude_m: 100}
  - {name: uav2, start: {x_m: 68, y_m: -520, heading: field}, altitude_m: 110}
  - {name: uav3, start: {x_m: 166, y_m: -411, heading: field}, altitude_m: 120}
guidance:
  phase_spacing_deg: auto
output:
  sample_period_s: 0.1
expect:
  infeasible: true
  infeasible_reasons: [orbit-none]
  infeasible_first_s_max: 0.0
  field_speed_m_s: [20.0, 0.001]
  range_err_m_max: 100
  min_separation_m_min: 50
  tight: FAIL
