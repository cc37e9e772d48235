# A mixed fleet (issue 5): the paper's scenario (configs/paper.yaml) with four vehicles, one of
# each setpoint-adapter path that flies the paper's formulation A (velocity addition: the
# airspeed varies, phase is kept by speed), spaced 90 degrees apart on the circle.
#
#   vehicle  adapter           stub autopilot (sim fleet)        command path
#   uav1     px4-multicopter   px4, unicycle (the paper's model)  OFFBOARD velocity + yaw rate
#   uav2     px4-fw-course     px4, fixed-wing                    Guided Course: course, airspeed
#   uav3     ardupilot-copter  ardupilot, multicopter (Copter)    GUIDED velocity (GUID_TIMEOUT 3 s)
#   uav4     ardupilot-plane   ardupilot, fixed-wing (Plane)      GUIDED_CHANGE_HEADING/SPEED/ALT
#
# The launcher (`sim fleet`, scripts/demo --mixed) gives each stub the scenario's limits below
# in its own parameter names and units (PX4 FW_AIRSPD_MIN/MAX/TRIM, SIM_FW_TURN_RMAX,
# FW_T_CLMB_MAX; ArduPilot AIRSPEED_MIN/MAX/CRUISE, TECS_CLMB_MAX, WPNAV_SPEED*), and
# writes each vehicle's adapter into the companion config. `--adapter VEHICLE=NAME` overrides
# one vehicle's adapter from the command line.
#
# Not in this fleet: px4-fw-offboard (PX4 fixed-wing position-only offboard, a moving carrot).
# It has no airspeed channel, so with it the whole fleet has to fly the constant-airspeed
# formulation B (guidance.formulation: B, phase kept by orbit radius) instead of A: a fleet
# shares one formulation (e.g. `--adapter uav2=px4-fw-offboard` with `formulation: B` under
# guidance).
#
# This is a copy of configs/paper.yaml (scenario files have no include/extend): origin, wind,
# target, obstacles and guidance are the paper's, kept identical by
# tests/test_launcher_personalities.py. What differs:
#   - uav4 starts north-west of the target, at [-1000, 1000] (the paper's three come from the
#     north-east and the south), 1170 m from the target (the others: 470-2060 m). In the
#     kinematic simulator (`sim scenario configs/mixed-fleet.yaml`) it keeps 125 m from every
#     obstacle, the others 54-139 m (54-128 m in paper.yaml), and no two vehicles
#     come closer than the 100 m that uav2 and uav3 start apart. (A 4th vehicle behind the
#     lower pair, e.g. at [30, -400], brings uav3 to within 0.1 m of an obstacle.)
#   - duration 600 s instead of 500: four vehicles take longer to reach 90-degree spacing. In
#     the simulator the gaps settle within 20 degrees at ~380 s; over the paper's 500 s the
#     last-100-s window holds 72-108 degrees (2 degrees of margin), over 600 s 79-101.
#   - altitudes 100, 110, 120, 130 m (one layer each).
# Coordinates: fleet-frame ENU metres (x east, y north) about the origin below.
name: mixed-fleet
duration_s: 600
dt_s: 0.02
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
wind_m_s: [0, 0]
target:
  start_m: [-400, 0]
  velocity_m_s: [0, 10]
vehicles:
  - {name: uav1, adapter: px4-multicopter, start: {x_m: 1400, y_m: 1000, heading: field},
     altitude_m: 100}
  - {name: uav2, adapter: px4-fw-course, start: {x_m: 30, y_m: -200, heading: field},
     altitude_m: 110}
  - {name: uav3, adapter: ardupilot-copter, start: {x_m: 30, y_m: -300, heading: field},
     altitude_m: 120}
  - {name: uav4, adapter: ardupilot-plane, start: {x_m: -1000, y_m: 1000, heading: field},
     altitude_m: 130}
obstacles:
  # As configs/paper.yaml (see there for why they are where they are).
  - {id: square_a, kind: polygon, points_m: [[-20, 20], [60, 20], [60, 100], [-20, 100]]}
  - {id: wall_a, kind: wall, points_m: [[-160, 380], [40, 380]]}
  - {id: square_b, kind: polygon, points_m: [[-320, 700], [-240, 700], [-240, 780], [-320, 780]]}
  - {id: wall_b, kind: wall, points_m: [[-520, 700], [-520, 950]]}
  - {id: mover, kind: polygon, points_m: [[520, 960], [600, 960], [600, 1040], [520, 1040]],
     velocity_m_s: [0, 5]}
guidance:
  preset: paper          # K_r 20, K_v 0.005, Q_source 20.4, r_d 300, v0 20, omega_max 0.2
  phase_spacing_deg: auto  # 360 / 4 = 90 degrees
  vortex_gain: 0.3       # the anti-stagnation vortex, as configs/paper.yaml
output:
  sample_period_s: 0.1
