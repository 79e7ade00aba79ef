# fincontroller service — development on a workstation without CAN hardware.
#
#   fincontroller run --config deploy/dev.yaml
#   FINCTL_SOCKET=/tmp/fincontroller.sock finctl status
#
# The default transport is python-can `virtual` (in-process): nothing else is on that bus,
# so after the 1 s start-up grace the daemon latches FAULT (sensor timeouts) — enough to
# try finctl, modes, refusals and faults. To run against the plant in another process,
# use the serial transport on a port of the pty hub (docs/operator.md, "Development":
# `python -m hil.canhub --ports 3 --dir /tmp/fin-can`, the plant on port0):
#   fincontroller run --config deploy/dev.yaml --set can.interface=serial \
#     --set can.channel=/tmp/fin-can/port1 --set supervision.sensor_timeout_cycles=200 \
#     --set supervision.overrun_trip_streak=1000 --set loop.spin_us=0
# (the ptys' hiccups exceed production's 2-cycle sensor timeout, and a loaded VM its
# overrun streak; deploy/hil.yaml relaxes them the same way)
can:
  interface: virtual
  channel: fin-dev

service:
  socket: /tmp/fincontroller.sock
  watchdog: false
  log_format: auto          # console on a terminal, JSON otherwise

loop:
  rate_hz: 1000
  fin_rate_hz: 200

realtime:                   # unprivileged: nothing to apply but gc.freeze
  sched_fifo_priority: null
  cpu_affinity: null
  mlockall: false
  gc_freeze: true

controller:
  name: pid1                # switch to mpc for the ESO-MPC law

modes:
  initial_authority: local  # the developer is the operator
