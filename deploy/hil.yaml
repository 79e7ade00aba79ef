# fincontroller service for hardware-in-the-loop runs against `fin-hil plant` (hil/rig.py
# and `fin-hil demo` set can.channel and service.socket per run).
#
# The transport is python-can `serial` over a pseudo-terminal per node (hil/canhub.py) on a
# development VM whose virtual CPUs are not dedicated: even a SCHED_FIFO busy loop there
# loses the CPU for up to ~50-200 ms at a time (measured: `python -m hil.jitter --fifo 50`,
# docs/hil.md). The sensor timeout is therefore 200 sensor cycles (200 ms) instead of
# production's 2, and an overrun streak must be long before it trips; every other limit is
# production's. On real hardware use deploy/fincontroller.yaml.
can:
  interface: serial
  channel: /tmp/fin-can/port1

service:
  socket: /tmp/fin-hil.sock
  watchdog: false
  log_format: json

loop:
  rate_hz: 1000
  fin_rate_hz: 200
  spin_us: 0                # leave the CPU to the plant node on a 2-core machine

realtime:
  sched_fifo_priority: 40   # applied when permitted (root), reported otherwise
  gc_freeze: true

supervision:
  sensor_timeout_cycles: 200
  overrun_trip_streak: 1000

controller:
  name: mpc

modes:
  initial_authority: remote
  ccu_timeout_s: 0.5        # CCU commands every 10 ms; the VM's stalls, as above
  conventional_speed_limit: # the rig's fin is rated for 43° up to its 18 kn design speed
    - {speed_kn: 0.0, limit_deg: 43.0}   # (paper §4.2 runs the 40° step and 26° sine there)
    - {speed_kn: 18.0, limit_deg: 43.0}
    - {speed_kn: 25.0, limit_deg: 30.0}
