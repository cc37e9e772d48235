# Suite scenario (docs/guidance.md section 12): the paper scenario (configs/paper.yaml) at 20 Hz, 700 s.
#
# Common to the suite: r_d 300 m, v0 20 m/s, airspeed 10-30 m/s, 0.2 rad/s, guidance at 20 Hz
# (guidance_period_s 0.05, the companion's loop) over a 0.025 s kinematic step. No preset is
# named: `sim suite configs/suite --out OUT` flies each file with the presets it is given.
# Tight criteria: every neighbour gap within +-5 deg of the spacing within 300 s of the start
# or of the last disturbance (a target leg change, or the last time a vehicle was within an
# obstacle's source window), and range error within 2 m from the later of that phase settle
# time and the last disturbance + 150 s, outside every source window.
#
# Identical to configs/paper.yaml (starts, 10 m/s target, the five obstacles, vortex 0.3) but
# guidance at 20 Hz and 700 s long, so that 300 s after the last obstacle leaves the windows
# fits in the run. |v_t - W| = 10 = v_max - v0: formulation A is feasible with no margin.
name: suite-paper
duration_s: 700
dt_s: 0.025
guidance_period_s: 0.05
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
wind_m_s: [0, 0]
target:
  start_m: [-400, 0]
  velocity_m_s: [0, 10]
vehicles:
  - {name: uav1, start: {x_m: 1400, y_m: 1000, heading: field}, altitude_m: 100}
  - {name: uav2, start: {x_m: 30, y_m: -200, heading: field}, altitude_m: 110}
  - {name: uav3, start: {x_m: 30, y_m: -300, heading: field}, altitude_m: 120}
obstacles:
  # On the lower UAVs' (uav2, uav3) obstacle-free path north from their starts:
  - {id: square_a, kind: polygon, points_m: [[-20, 20], [60, 20], [60, 100], [-20, 100]]}
  - {id: wall_a, kind: wall, points_m: [[-160, 380], [40, 380]]}
  # ... and on their turn west onto the circle:
  - {id: square_b, kind: polygon, points_m: [[-320, 700], [-240, 700], [-240, 780], [-320, 780]]}
  - {id: wall_b, kind: wall, points_m: [[-520, 700], [-520, 950]]}
  # Moving at 5 m/s along +y ("vertically" in the paper's plane), across uav1's path west:
  - {id: mover, kind: polygon, points_m: [[520, 960], [600, 960], [600, 1040], [520, 1040]],
     velocity_m_s: [0, 5]}
guidance:
  phase_spacing_deg: auto
  vortex_gain: 0.3
output:
  sample_period_s: 0.1
