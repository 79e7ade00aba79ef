# Controller configuration: fin loop, swashplate PD (eq. 39), PID baselines (eq. 42).
# Degrees at this edge; the code converts to SI once at load.
fin_loop_period_s: 0.005     # Ts of the fin loop (paper: 5 ms)
base_tick_s: 0.001           # swashplate PD / valve command tick (1 kHz)
swash_limit_deg: 30.0        # |α_s| ≤ u_max (Table 1: maximum swashplate angle)
fin_limit_deg: 43.0          # maximum commanded fin angle (Table 1)

swash_pd:                    # eq. 39, output = servo-valve current [A]
  kp_a_per_rad: 0.08         # full rated current (10 mA) at 7.2° swashplate error
  kd_a_s_per_rad: 0.0004
  beta: 0.5                  # β_cs, incomplete derivative
  current_limit_a: 0.010     # rated current of the servo valve

# Reading of the paper's PID gains: e in degrees of fin angle, u in volts of a ±10 V
# swashplate set-point (10 V = 30°), i.e. one output unit = 3° of swashplate.
pid_reading:
  error_unit_deg: 1.0
  output_unit_swash_deg: 3.0

pid_presets:
  pid1: {kp: 0.5409, ki: 1.7892, kd: 0.00228, beta: 0.9, integral_limit: 0.2}
  pid2: {kp: 0.708, ki: 1.2097, kd: 0.00345, beta: 0.9, integral_limit: 0.2}
