# Suite scenario (docs/guidance.md section 12): an obstacle (40 m disc) crossing the orbit at 15 m/s.
#
# Common to the suite: r_d 300 m, v0 20 m/s, airspeed 10-30 m/s, 0.2 rad/s, guidance at 20 Hz
# (guidance_period_s 0.05, the companion's loop) over a 0.025 s kinematic step. No preset is
# named: `sim suite configs/suite --out OUT` flies each file with the presets it is given.
# Tight criteria: every neighbour gap within +-5 deg of the spacing within 300 s of the start
# or of the last disturbance (a target leg change, or the last time a vehicle was within an
# obstacle's source window), and range error within 2 m from the later of that phase settle
# time and the last disturbance + 150 s, outside every source window.
#
# Stationary target at the origin (so the crossing geometry is fixed); three vehicles. A
# 40 m-radius disc moves west at 15 m/s along y = 100 m, crossing the orbit twice, centred
# over the target at about t = 200 s (from x = 3000 m at t = 0). It enters the source
# windows (650 m from its inflated edge) at about t = 100 s and leaves them at about 300 s.
name: suite-fast-obstacle
duration_s: 650
dt_s: 0.025
guidance_period_s: 0.05
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
wind_m_s: [0, 0]
target:
  start_m: [0, 0]
  velocity_m_s: [0, 0]
vehicles:
  - {name: uav1, start: {x_m: 350, y_m: -606, heading: field}, altitude_m: 100}
  - {name: uav2, start: {x_m: 468, y_m: -520, heading: field}, altitude_m: 110}
  - {name: uav3, start: {x_m: 566, y_m: -411, heading: field}, altitude_m: 120}
obstacles:
  - {id: mover15, kind: circle, center_m: [3000, 100], radius_m: 40, velocity_m_s: [-15, 0]}
guidance:
  phase_spacing_deg: auto
output:
  sample_period_s: 0.1
