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

# The MPC controller's own nominal model of the fin loop (eq. 17–19). These are the
# controller's design values, not the plant's truth (hil/plant.yaml is never read here).
model:
  pump_displacement_ml_rev: 130.0   # Table 1, at full swashplate
  pump_speed_rpm: 1460.0            # motor rated speed (Table 1)
  swash_full_deg: 30.0              # swashplate angle of full displacement
  area_m2: 9.606e-3                 # A_e: cap (Ø90) + annulus (Ø90/Ø63) of the force couple
  rocker_radius_m: 0.3005           # R = 0.425 / (2 sin 45°)
  bulk_modulus_pa: 7.0e8            # with entrained air
  line_volume_m3: 3.5e-3            # per line, cylinder side + pipe (controller's nominal)
  inertia_kg_m2: 1000.0             # fin + rocker + added inertia
  leakage_m3_s_pa: 1.1e-11          # total (pump internal + external)
  viscous_n_m_s_rad: 0.0
  discretisation: zoh               # eq. 19: euler (the paper) | zoh (exact hold, default: see docs/tuning.md)
  kinematic_compensation: true      # input v = α_s/cos α (rocker y = R sin α), see docs/tuning.md
  swash_time_constant_s: 0.010      # swashplate loop (PD + valve) as a first-order lag; 0 = eq. 17

# ESO-based MPC (eq. 21–38); tuning rationale in docs/tuning.md.
mpc:
  horizon: 20                       # N_p (×5 ms = 100 ms)
  q_angle: 1.0e4                    # Q on the angle error [1/rad²]
  q_rate: 1.0e2                     # Q on the rate error [s²/rad²]
  r: 1000.0                         # R on the swashplate increment [1/rad²]
  p: 1000.0                         # P on the swashplate-equivalent disturbance increment Φ·v̄
  swash_rate_deg_s: 750.0           # increment limit ᾱ_s = 750°/s × Ts (full stroke ≈ 80 ms)
  td:
    r0_deg_s2: 800.0                # planner acceleration bound r0
    h0_ts: 1.5                      # fhan filter step h0 = 1.5·Ts (h0 = Ts passes the target)
    rate_fraction: 0.95             # planned-rate clamp, fraction of the no-load pump rate
    kinematic_rate_limit: true      # clamp grows as 1/cos α* (rocker kinematics)
    command_feedforward: true       # track a moving command (rate from its differences)
    command_frame_max_s: 0.02       # ... also one that arrives in frames this far apart (CCU: 10 ms)
    approach_hold_back_deg: 0.5     # a jump towards 0° (not across it): plan stops this short, 0 = off
    approach_rate_deg_s: 3.0        # ... then creeps onto the target (above the Stribeck rate)
    approach_start_deg: 0.5         # ... starting once the plan is this near the held-back point
    approach_min_jump_deg: 1.0      # ... on a set-point jump at least this big (not a 10 ms command stream)
  eso:
    theta: 40.0                     # observer bandwidth θ [rad/s]
    k: [4.0, 6.0, 4.0, 1.0]         # k_o1…k_o4: M_K (eq. 31) with all roots at −1 (observer error roots incl. the model: docs/tuning.md)
    gamma: 0.95                     # fal exponents α_i = iγ − (i−1)
    lam: 1.0                        # λ of fal, on the scaled error θ³·e
    input: measured                 # u of eq. 30: measured swashplate (saturated) | setpoint
    discretisation: zoh             # model part of eq. 30: euler (as printed) | zoh (exact)
    rate: base_tick                 # ESO sampled at: fin_loop (Ts, eq. 30 as written) | base_tick (every sensor sample)
  solver:
    backend: proxqp                 # proxqp | daqp
    eps_abs: 1.0e-9
    eps_duality_gap: 1.0e-9
    max_iter: 200
    max_iter_in: 200
    mu_in: 1.0e-2
    refinement_steps: 2             # ProxQP nb_iterative_refinement (its default 10 only costs time here)
    feasibility_tol: 1.0e-7
