# Truth model of the fin EHSS (design.md §4). Every leaf: value, unit, source, and the
# physical range [min, max] that overrides (--plant-set KEY=VALUE) are checked against.
# "Table 1" is the paper's Table 1; "assumed" values are engineering estimates within
# the sourced range, chosen in docs/calibration.md.

pump:
  displacement_m3_per_rev: {value: 1.30e-4, unit: m^3/rev, min: 5.0e-5, max: 2.5e-4, source: "Table 1: 130 ml/r at full swash"}
  speed_rpm: {value: 1460.0, unit: rpm, min: 300.0, max: 3100.0, source: "Table 1 motor rated speed; design.md: motor-driven pump"}
  max_swash_deg: {value: 30.0, unit: deg, min: 10.0, max: 30.0, source: "Table 1: maximum angle of the swashplate"}
  leakage_internal: {value: 6.6e-12, unit: m^3/(s*Pa), min: 0.0, max: 5.0e-11, source: "design.md: 1.1e-11 total (eta_v 0.95 at 14 MPa), 60 % internal"}
  leakage_external: {value: 4.4e-12, unit: m^3/(s*Pa), min: 0.0, max: 5.0e-11, source: "design.md: 40 % of the total is external"}

fluid:
  bulk_modulus_pa: {value: 7.0e8, unit: Pa, min: 5.0e8, max: 1.0e9, source: "design.md: 0.7 GPa with entrained air, range 0.5-1.0 GPa"}

circuit:
  line_volume_m3: {value: 1.5e-3, unit: m^3, min: 2.0e-4, max: 6.0e-3, source: "assumed: per line, pipes HPU to mechanical unit + manifolds + dead chamber volume"}
  charge_pressure_pa: {value: 1.5e6, unit: Pa, min: 3.0e5, max: 3.0e6, source: "design.md: ~1.5 MPa replenishing pressure"}
  relief_pressure_pa: {value: 1.4e7, unit: Pa, min: 5.0e6, max: 2.5e7, source: "Table 1: maximum pressure of fin angle system 14 MPa"}
  relief_conductance: {value: 3.2e-9, unit: m^3/(s*Pa), min: 1.0e-10, max: 2.0e-8, source: "assumed: full pump flow at 1 MPa above cracking"}
  check_valve_conductance: {value: 2.0e-8, unit: m^3/(s*Pa), min: 1.0e-10, max: 4.0e-8, source: "assumed: full pump flow at 0.16 MPa below charge pressure"}
  cylinder_leakage: {value: 1.0e-13, unit: m^3/(s*Pa), min: 0.0, max: 1.0e-11, source: "assumed: C_fe, seal leakage of the equivalent cylinder (eq. 8)"}

cylinder:
  piston_diameter_m: {value: 0.090, unit: m, min: 0.03, max: 0.3, source: "Table 1"}
  rod_diameter_m: {value: 0.063, unit: m, min: 0.01, max: 0.2, source: "Table 1"}
  stroke_m: {value: 0.425, unit: m, min: 0.1, max: 1.0, source: "Table 1"}
  seal_friction_n: {value: 800.0, unit: N, min: 0.0, max: 2.0e4, source: "assumed: Coulomb seal friction per equivalent cylinder"}

rocker:
  arm_m: {value: 0.3005, unit: m, min: 0.1, max: 1.0, source: "design.md: R = 0.425/(2 sin 45 deg), y = R sin(alpha)"}
  stop_deg: {value: 45.0, unit: deg, min: 30.0, max: 60.0, source: "Table 1: mechanical limit of fin angle"}
  stop_stiffness_nm_per_rad: {value: 5.0e7, unit: N*m/rad, min: 1.0e6, max: 1.0e9, source: "assumed: steel stop with rubber pad"}
  stop_damping_nms_per_rad: {value: 2.0e5, unit: N*m*s/rad, min: 0.0, max: 1.0e7, source: "assumed: about 0.45 damping ratio of the contact"}

fin:
  inertia_kg_m2: {value: 1000.0, unit: kg*m^2, min: 300.0, max: 3000.0, source: "design.md: ~1000 kg m^2 incl. added inertia"}
  area_m2: {value: 3.0, unit: m^2, min: 0.5, max: 20.0, source: "design.md"}
  chord_m: {value: 1.8, unit: m, min: 0.3, max: 5.0, source: "design.md"}
  lift_slope_per_rad: {value: 2.4, unit: 1/rad, min: 1.0, max: 6.0, source: "design.md: lift slope ~2.4 /rad"}
  lift_coefficient_max: {value: 1.25, unit: "1", min: 0.5, max: 2.0, source: "assumed: low-aspect-ratio fin stalls near 30 deg, C_L,max ~1.25"}
  cp_offset_chords: {value: 0.05, unit: "1", min: 0.0, max: 0.15, source: "design.md: centre of pressure 0.05-0.1 c off the stock"}
  rate_lift_arm_chords: {value: 0.4, unit: "1", min: 0.0, max: 1.0, source: "assumed: 3/4-chord point 0.4 c behind the stock (pitch-rate lift)"}
  rotation_drag_nms2: {value: 500.0, unit: N*m*s^2/rad^2, min: 0.0, max: 1.0e4, source: "assumed: flat-plate drag of the rotating fin, C_D 1.2 (zero speed)"}
  weight_n: {value: 2.5e4, unit: N, min: 0.0, max: 2.0e5, source: "assumed: fin + shaft, ~2.5 t"}
  gravity_arm_m: {value: 0.05, unit: m, min: -0.5, max: 0.5, source: "assumed: l_fg of eq. 16"}
  buoyancy_n: {value: 5.0e3, unit: N, min: 0.0, max: 1.0e5, source: "assumed: ~0.5 m^3 displaced"}
  buoyancy_arm_m: {value: 0.06, unit: m, min: -0.5, max: 0.5, source: "assumed: l_fb of eq. 16"}

friction:
  bearing_radius_m: {value: 0.15, unit: m, min: 0.02, max: 0.5, source: "assumed: r_f1 = r_f2 of eq. 15"}
  mu_coulomb: {value: 0.10, unit: "1", min: 0.0, max: 0.3, source: "design.md: mu 0.1-0.15"}
  mu_static: {value: 0.15, unit: "1", min: 0.0, max: 0.4, source: "design.md: mu 0.1-0.15 (break-away)"}
  stribeck_rate_rad_s: {value: 0.02, unit: rad/s, min: 1.0e-4, max: 1.0, source: "assumed: Stribeck velocity of eq. 15"}
  viscous_nms_per_rad: {value: 300.0, unit: N*m*s/rad, min: 0.0, max: 1.0e5, source: "assumed: bearing + seal viscous term"}
  bearing_load_factor: {value: 2.0, unit: "1", min: 1.0, max: 5.0, source: "assumed: F_f1 + F_f2 over the applied load (cantilever shaft, eq. 15)"}

ship:
  speed_kn: {value: 18.0, unit: kn, min: 0.0, max: 35.0, source: "paper 4.2: 18 kn design speed; 0 kn = zero-speed mode"}
  water_density_kg_m3: {value: 1025.0, unit: kg/m^3, min: 990.0, max: 1035.0, source: "sea water"}

swashplate:
  valve_natural_frequency_hz: {value: 60.0, unit: Hz, min: 10.0, max: 300.0, source: "design.md: servo valve 2nd order ~60 Hz (eq. 6)"}
  valve_damping: {value: 0.8, unit: "1", min: 0.2, max: 2.0, source: "design.md: zeta ~0.8"}
  valve_rated_current_a: {value: 0.010, unit: A, min: 0.001, max: 0.2, source: "assumed: +-10 mA servo valve"}
  valve_rated_flow_m3_s: {value: 5.0e-4, unit: m^3/s, min: 5.0e-5, max: 2.0e-3, source: "Table 1: 30 L/min at 7 MPa (K_sq x_sv,max of eq. 1)"}
  valve_pressure_coefficient: {value: 3.5e-11, unit: m^3/(s*Pa), min: 0.0, max: 1.0e-9, source: "assumed: K_sc of eq. 1 (half of rated flow per supply pressure)"}
  piston_area_m2: {value: 5.77e-4, unit: m^2, min: 5.0e-5, max: 5.0e-3, source: "assumed: sized for an 80 ms full stroke (design.md: 60-100 ms)"}
  lever_m: {value: 0.06, unit: m, min: 0.01, max: 0.3, source: "assumed: R_s of eq. 5"}
  failsafe_return_s: {value: 0.15, unit: s, min: 0.01, max: 2.0, source: "assumed: with the valve driver disabled the pump's neutral function vents the servo piston and its centring springs swivel the swashplate to zero (time constant)"}
  mass_kg: {value: 3.0, unit: kg, min: 0.1, max: 50.0, source: "assumed: m_s of eq. 3, swashplate + piston equivalent"}
  viscous_damping_ns_per_m: {value: 300.0, unit: N*s/m, min: 0.0, max: 1.0e5, source: "assumed: b_sc of eq. 3"}
  total_volume_m3: {value: 8.0e-5, unit: m^3, min: 1.0e-5, max: 1.0e-3, source: "assumed: V_st of eq. 2"}
  leakage: {value: 1.0e-12, unit: m^3/(s*Pa), min: 0.0, max: 1.0e-10, source: "assumed: C_stc of eq. 2"}
  control_pressure_pa: {value: 7.0e6, unit: Pa, min: 1.0e6, max: 2.0e7, source: "Table 1: work pressure of swashplate system 7 MPa"}

sensors:
  fin_resolution_deg: {value: 0.01, unit: deg, min: 0.0, max: 1.0, source: "assumed: 0.01 deg steps (a 15-bit absolute encoder over 360 deg resolves 0.011 deg; 16 bits 0.0055)"}
  fin_noise_deg: {value: 0.0, unit: deg, min: 0.0, max: 1.0, source: "set per run (--noise-deg)"}
  fin_delay_s: {value: 0.001, unit: s, min: 0.0, max: 0.05, source: "assumed: one sample of sensor + bus latency"}
  swash_resolution_deg: {value: 0.02, unit: deg, min: 0.0, max: 1.0, source: "assumed: swashplate potentiometer + 12-bit ADC"}
  swash_noise_deg: {value: 0.0, unit: deg, min: 0.0, max: 1.0, source: "set per run (--noise-deg)"}
  swash_delay_s: {value: 0.0, unit: s, min: 0.0, max: 0.05, source: "assumed: read in the same tick"}

integration:
  step_s: {value: 1.0e-4, unit: s, min: 1.0e-6, max: 1.0e-4, source: "design.md §4: fixed step <= 0.1 ms (semi-implicit Euler)"}
