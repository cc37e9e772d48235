mission:
  "epoch\nsecond line": now
  epoch: now
  time_scale: 1.0
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
vehicles:
  - name: uav1
    link: "serial:///dev/ttyAMA0:921600"
    sysid: 1
    adapter: px4-multicopter
    driver: pymavlink
    altitude_m: 100
    stub: false
  - name: uav2
    link: "udpin://127.0.0.1:14541"
    sysid: 2
    altitude_m: 110
guidance:
  preset: companion-20hz
  standoff_radius_m: 300
  phase_spacing_deg: auto
target:
  start_m: [-400, 0]
  velocity_m_s: [0, 10]
obstacles:
  - {id: mast, kind: circle, center_deg: [47.3985, 8.5461], radius_m: 40}
rates:
  guidance_hz: 20
watchdogs:
  telemetry_timeout_s: 0.5
  heartbeat_timeout_s: 3.0
  target_timeout_s: 2.0
  connect_timeout_s: 15.0
offboard:
  auto_enter: true
  resume: never
preflight:
  on_mismatch: warn
end_of_mission: hold
logging: {jsonl: true, tlog: true, level: info, max_file_mb: 100, files_kept: 5}
