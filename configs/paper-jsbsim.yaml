# The paper's scenario flown by JSBSim aircraft (sim fleet --airframe jsbsim; default J3Cub).
#
# The same target, obstacles, starts, standoff (300 m) and gains as configs/paper.yaml; what a
# Piper Cub cannot do as the paper's unicycle does is scaled to it:
#   - airspeed 22..34 m/s and a field speed of 26 m/s (the paper's 20 m/s is 1.2 x the J3Cub's
#     16.6 m/s stall at 588 m AMSL; 22 is 1.3 x stall, 34 about a Cub's cruise). The phase
#     keeping slows down and speeds up about the field speed: with 22..28 about 24 it ran out
#     of room (the kinematic fixed-wing on px4-fw-course: 25 m, 47 deg; with 22..34 about 26:
#     4-5 m, 13 deg);
#   - climb limit 2 m/s (what its 65 hp gives at these speeds; the autopilots' 5 m/s is not);
#   - turn-rate limit 0.2 rad/s as the paper: a 28-degree bank at 26 m/s, within the 45-50
#     degree roll limits of ArduPlane and PX4. The loiter radius floor 26 / 0.2 = 130 m is
#     well inside the 300 m standoff.
name: paper-jsbsim
duration_s: 500
dt_s: 0.02
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
wind_m_s: [0, 0]
target:
  start_m: [-400, 0]
  velocity_m_s: [0, 10]
vehicles:
  - {name: uav1, start: {x_m: 1400, y_m: 1000, heading: field}, altitude_m: 100,
     limits: {airspeed_min_m_s: 22, airspeed_max_m_s: 34, climb_rate_max_m_s: 2}, adapter: px4-fw-course}
  - {name: uav2, start: {x_m: 30, y_m: -200, heading: field}, altitude_m: 110,
     limits: {airspeed_min_m_s: 22, airspeed_max_m_s: 34, climb_rate_max_m_s: 2}, adapter: px4-fw-course}
  - {name: uav3, start: {x_m: 30, y_m: -300, heading: field}, altitude_m: 120,
     limits: {airspeed_min_m_s: 22, airspeed_max_m_s: 34, climb_rate_max_m_s: 2}, adapter: px4-fw-course}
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
  preset: phase-pi       # the default preset (the paper's gains with the phase-keeping of docs/guidance.md)
  field_speed_m_s: 26
  airspeed_min_m_s: 22
  airspeed_max_m_s: 34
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
