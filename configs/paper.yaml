# The paper's scenario (the paper, section 4), as its text describes it.
#
# From the paper: three UAVs start at [1400, 1000], [30, -200] and [30, -300]; the target starts
# at [-400, 0] and moves at 10 m/s along +y; loiter radius 300 m; commanded speed 20 m/s; turn
# rate limit 0.2 rad/s; no wind; K_r = 20, K_v = 0.005, Q_sink = 20, Q_source = 20.4; 120 degrees
# between UAVs; initial velocity along the field; 500 s.
#
# Chosen here (the text is silent on obstacle sizes and places): "two wall-like and square
# obstacles in the path of the two lower UAVs" and "a square obstacle moving at 5 m/s in the
# vertical direction". They are placed ACROSS the paths that uav2 and uav3 fly without
# obstacles (tests/test_paper_scenario.py checks that the obstacle-free paths cross them):
#   - wall_a, wall_b: two 200 m walls in front of the lower UAVs as they first head for the
#     target (west-north-west of their starts);
#   - square_a, square_b: 80 m squares on their paths as they join the circle;
#   - mover: an 80 m square moving +y at 5 m/s that crosses the lower UAVs' early paths.
# Coordinates: fleet-frame ENU metres (x east, y north) about the origin below.
name: paper
duration_s: 500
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
  preset: paper          # K_r 20, K_v 0.005, Q_source 20.4, r_d 300, v0 20, omega_max 0.2
  phase_spacing_deg: auto  # 360 / 3 = 120 degrees
  # The paper solves the potential field's singular points with the "modified potential
  # approach" of its reference [2] (Li et al. 2011, local minima). Here that is the
  # anti-stagnation vortex (guidance.md 2.6): 0.3 x Q_source at the inflated boundary, its
  # sense latched per obstacle. Without it, a vehicle that meets a square head-on (uav2 and
  # square_a) flies into it: at the stagnation point the target's 10 m/s adds to the field's
  # 20 m/s against the 20.4 m/s source (guidance.md 3.2).
  vortex_gain: 0.3
output:
  sample_period_s: 0.1
