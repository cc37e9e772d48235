# Suite scenario (docs/guidance.md section 12): a fixed obstacle that the moving orbit sweeps over.
#
# Common to the suite: r_d 300 m, v0 20 m/s, airspeed 10-30 m/s, 0.2 rad/s, guidance at 20 Hz
# (guidance_period_s 0.05, the companion's loop) over a 0.025 s kinematic step. No preset is
# named: `sim suite configs/suite --out OUT` flies each file with the presets it is given.
# Tight criteria: every neighbour gap within +-5 deg of the spacing within 300 s of the start
# or of the last disturbance (a target leg change, or the last time a vehicle was within an
# obstacle's source window), and range error within 2 m from the later of that phase settle
# time and the last disturbance + 150 s, outside every source window.
#
# Target 10 m/s along +y from (0, 0); a 60 m square centred on x = 300 m (on the orbit's
# east edge) at y = 1500 m: the orbit's ring sweeps across it as the target passes,
# around t = 100-200 s (the obstacle is in the source windows for most of 0-300 s).
name: suite-orbit-sweeps-obstacle
duration_s: 650
dt_s: 0.025
guidance_period_s: 0.05
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
wind_m_s: [0, 0]
target:
  start_m: [0, 0]
  velocity_m_s: [0, 10]
vehicles:
  - {name: uav1, start: {x_m: 350, y_m: -606, heading: field}, altitude_m: 100}
  - {name: uav2, start: {x_m: 468, y_m: -520, heading: field}, altitude_m: 110}
  - {name: uav3, start: {x_m: 566, y_m: -411, heading: field}, altitude_m: 120}
obstacles:
  - {id: on_orbit, kind: polygon, points_m: [[270, 1470], [330, 1470], [330, 1530], [270, 1530]]}
guidance:
  phase_spacing_deg: auto
output:
  sample_period_s: 0.1
