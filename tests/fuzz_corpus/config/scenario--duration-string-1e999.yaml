name: paper
duration_s: 1e999
dt_s: 0.02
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
  - {id: square_a, kind: polygon, points_m: [[-20, 20], [60, 20], [60, 100], [-20, 100]]}
  - {id: wall_a, kind: wall, points_m: [[-160, 380], [40, 380]]}
  - {id: square_b, kind: polygon, points_m: [[-320, 700], [-240, 700], [-240, 780], [-320, 780]]}
  - {id: wall_b, kind: wall, points_m: [[-520, 700], [-520, 950]]}
  - {id: mover, kind: polygon, points_m: [[520, 960], [600, 960], [600, 1040], [520, 1040]],
     velocity_m_s: [0, 5]}
guidance:
  preset: paper
  phase_spacing_deg: auto
  vortex_gain: 0.3
output:
  sample_period_s: 0.1
