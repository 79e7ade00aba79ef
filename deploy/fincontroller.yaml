# fincontroller service — production (the ship): socketcan can0, 1 kHz, real-time settings.
# Install as /etc/fincontroller/fincontroller.yaml; check with
#   fincontroller run --config /etc/fincontroller/fincontroller.yaml --check
# Every key and its range: fincontroller/service_config.py; operators: docs/operator.md.
can:
  interface: socketcan
  channel: can0             # bit rate is set on the link (systemd-networkd [CAN] BitRate=1M)
  bitrate: 1000000

service:
  socket: /run/fincontroller/control.sock   # RuntimeDirectory of the unit; mode 0660
  socket_group: fincontroller               # operators are members of this group
  watchdog: true            # WATCHDOG=1 while the loop is healthy (unit: WatchdogSec=2s)
  log_format: json          # journald
  log_level: info

loop:
  rate_hz: 1000             # base tick: swashplate PD + valve command
  fin_rate_hz: 200          # fin loop: TD -> ESO -> MPC (Ts = 5 ms)
  spin_us: 150              # busy-wait before each deadline (lateness vs CPU)

realtime:
  sched_fifo_priority: 80   # loop thread; the unit allows it via LimitRTPRIO=90
  cpu_affinity: [1]         # loop thread on CPU 1 (isolate it: isolcpus/nohz_full)
  mlockall: true            # unit: LimitMEMLOCK=infinity
  gc_freeze: true
  required: true            # a setting not applied refuses the start (exit 1), not just a warning

controller:
  name: mpc                 # pid1 | pid2 (the paper's baselines) | mpc
  config: null              # a site file laid over the packaged controller.yaml (only what differs); null: none
  overrides: []

supervision:
  sensor_timeout_cycles: 2.0  # timeout = 2 x DBC cycle time -> detected within 3 cycles
  startup_grace_s: 1.0
  e2e_trip_consecutive: 3
  e2e_window_frames: 20       # ... or e2e_trip_in_window bad ones among a sensor's last 20 frames trip
  e2e_trip_in_window: 5
  over_travel_deg: 44.0
  mechanical_stop_deg: 45.0  # the fin's stop (rocker, at most 45°): over_travel_deg must be inside it
  follow_up: {band_deg: 3.0, warning_s: 1.0, trip_s: 3.0}
  hpu:
    pressure_warning_mpa: 14.5      # relief valve at 14 MPa
    pressure_trip_mpa: 15.5
    charge_warning_mpa: 1.2         # charge (replenishing) pressure ~1.5 MPa
    charge_trip_mpa: 0.8
    oil_temperature_warning_c: 60.0
    oil_temperature_trip_c: 70.0
    oil_level_warning_pct: 30.0
    oil_level_trip_pct: 15.0
  solver_trip_streak: 5
  overrun_trip_streak: 5
  bus_trip_s: 0.1
  # STANDBY/FAULT output. valve_neutral: 0 A, driver disabled (the issue's requirement).
  # A pump whose swashplate has no centring spring keeps its displacement with a neutral
  # valve, and the fin keeps moving: then use swash_zero (docs/operator.md, "Modes").
  safe_state: valve_neutral

modes:
  initial_authority: remote
  ccu_timeout_s: 0.1        # CCU command older than this: CONVENTIONAL/ZERO_SPEED -> PARK
  # |fin angle| limit in CONVENTIONAL mode vs ship speed (linear; held beyond the ends).
  # PLACEHOLDER: set it from the fin's structural rating before sea trials.
  conventional_speed_limit:
    - {speed_kn: 0.0, limit_deg: 30.0}
    - {speed_kn: 14.0, limit_deg: 30.0}
    - {speed_kn: 18.0, limit_deg: 22.0}
    - {speed_kn: 24.0, limit_deg: 12.4}
    - {speed_kn: 30.0, limit_deg: 8.0}
  zero_speed_max_kn: 3.0    # ZERO_SPEED only at or below this ship speed
  zero_speed_limit_deg: 43.0
  local_limit_deg: 43.0
