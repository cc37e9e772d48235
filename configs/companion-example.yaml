# A companion config for real vehicles (example; check it with `companion check-config FILE`).
# All durations and rates are mission time. Coordinates: fleet-frame ENU metres about `origin`,
# or lat/lon (`*_deg` keys).
mission:
  epoch: now            # UTC: now, unix seconds or ISO-8601; share it across machines (NTP)
  time_scale: 1.0
  # duration_s: 900     # end the mission (end_of_mission action) after this
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
vehicles:
  # The autopilot on the companion computer's UART (PX4: MAV_0_CONFIG on TELEM2).
  - name: uav1
    link: "serial:///dev/ttyAMA0:921600"
    sysid: 1
    # Command path (docs/autopilots.md: Setpoint adapters): px4-multicopter | px4-fw-offboard |
    # px4-fw-course | ardupilot-copter | ardupilot-plane
    adapter: px4-multicopter
    driver: pymavlink    # or mavsdk (px4-multicopter only): MAVSDK drives the link
    altitude_m: 100
    stub: false          # a real aircraft: the companion never arms it or takes off itself
    # MAVLink 2 signing: a 32-byte key file (mode 0600); require drops unsigned telemetry.
    # signing: {key_file: /etc/uav-companion/uav1.key, require: true}
  # A PX4 SITL instance on this machine (API link: PX4 sends from 14581 to 14541).
  - name: uav2
    link: "udpin://127.0.0.1:14541"
    sysid: 2
    altitude_m: 110
guidance:
  preset: companion-20hz      # the paper's numbers with K_psi = 1/s for a 20 Hz loop
  standoff_radius_m: 300
  phase_spacing_deg: auto
target:
  start_m: [-400, 0]
  velocity_m_s: [0, 10]
# Several target groups instead of `target` (docs/operations.md, "Target groups"): each its
# target, its vehicles (each vehicle in one group) and optional standoff_radius_m, orbit_sense
# and guidance overrides; phase keeping within each group, obstacles shared.
# groups:
#   - {name: north, target: {start_m: [0, 1500]}, vehicles: [uav1]}
#   - {name: south, target: {start_m: [0, -1500]}, vehicles: [uav2], standoff_radius_m: 250}
obstacles:
  - {id: mast, kind: circle, center_deg: [47.3985, 8.5461], radius_m: 40}
rates:
  guidance_hz: 20
watchdogs:
  telemetry_timeout_s: 0.5   # older vehicle state: send nothing (PX4's COM_OF_LOSS_T acts)
  heartbeat_timeout_s: 3.0
  target_timeout_s: 2.0
  connect_timeout_s: 15.0
# Engagement is not a config key: the companion takes a vehicle only when an operator engages
# it (`companion run --engage all|uav1,...`, `companion engage --log LOGDIR uav1` on a running
# one, the bus's signed engage) or a valid restart record says so (docs/operations.md).
offboard:
  auto_enter: true           # stream 1 s, then request OFFBOARD; confirmed from HEARTBEAT
  resume: never              # after the companion's own loss: never / after-own-loss
preflight:
  on_mismatch: warn          # warn / refuse (COM_OF_LOSS_T, COM_OBL_RC_ACT, speed limits)
  # Course paths (px4-fw-course, ardupilot-plane) need the autopilot's own fence with an action
  # that ends the flight (PX4 GF_ACTION 2/3/5 + GF_MAX_HOR_DIST; ArduPlane FENCE_ENABLE, circle,
  # FENCE_ACTION 1/8): nothing else stops a fly-away if the companion dies. true = fly anyway
  # (warned at every start).
  accept_flyaway_risk: false
  concurrency: 32            # vehicles started at once (connect, rates, parameters, checks)
  vehicle_timeout_s: 60      # one vehicle's whole start-up; beyond it the vehicle is failed
end_of_mission: hold         # hold / return / none
# Logs rotate by size: ticks.jsonl -> ticks.1.jsonl ... (tlogs alike), files_kept per log.
logging: {jsonl: true, tlog: true, level: info, max_file_mb: 100, files_kept: 5}
# Distributed mode (one companion per aircraft; docs/distributed.md): list only this
# companion's own vehicle above and share the fleet over an MQTT broker.
# mqtts:// is TLS verified against the system CA store (ca_file: pin a CA); mqtt:// (plain
# text) only to a loopback broker unless insecure: true; never credentials in the URL.
# bus: {url: "mqtts://10.0.0.1:8883", fleet: alpha, username: uav1,
#       password_file: /etc/uav-companion/bus.pw, target_from_bus: true}
