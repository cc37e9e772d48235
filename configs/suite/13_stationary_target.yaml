# Suite scenario (docs/guidance.md section 12): a stationary target, three vehicles (the easy baseline).
#
# Common to the suite: r_d 300 m, v0 20 m/s, airspeed 10-30 m/s, 0.2 rad/s, guidance at 20 Hz
# (guidance_period_s 0.05, the companion's loop) over a 0.025 s kinematic step. No preset is
# named: `sim suite configs/suite --out OUT` flies each file with the presets it is given.
# Tight criteria: every neighbour gap within +-5 deg of the spacing within 300 s of the start
# or of the last disturbance (a target leg change, or the last time a vehicle was within an
# obstacle's source window), and range error within 2 m from the later of that phase settle
# time and the last disturbance + 150 s, outside every source window.
#
# Target still at (-400, 0): the speed channel has its full 10-30 m/s authority everywhere
# (|v_t - W| = 0), so this separates the phase law itself from the target's motion.
name: suite-stationary
duration_s: 600
dt_s: 0.025
guidance_period_s: 0.05
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
wind_m_s: [0, 0]
target:
  start_m: [-400, 0]
  velocity_m_s: [0, 0]
vehicles:
  - {name: uav1, start: {x_m: -50, y_m: -606, heading: field}, altitude_m: 100}
  - {name: uav2, start: {x_m: 68, y_m: -520, heading: field}, altitude_m: 110}
  - {name: uav3, start: {x_m: 166, y_m: -411, heading: field}, altitude_m: 120}
guidance:
  phase_spacing_deg: auto
output:
  sample_period_s: 0.1
