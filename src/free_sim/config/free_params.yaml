# FREE lumped-model parameter sets (free_sim.model.load_parameter_set).
#
# Source: S. Habibian, "Analysis and Control of Fiber-Reinforced Elastomeric Enclosures
# (FREEs)", M.S. thesis, Bucknell University, 2019 ("thesis" below; App. A = MATLAB code).
#
# Units SI.  winding_angle_deg is SIGNED: Γ < 0 rotates positively with pressure, Γ > 0
# negatively (thesis Fig. 2.14).  You may give winding_angle (rad) instead.
#   end_cap_inertia: null  -> I_l = m_l·R²            (App. A: I_l = m_l*R^2)
#   external_force:  null  -> F_l = m_l·g along +s     (App. A: F_l = m_l*9.81, "F_l = F_gravity")
# Optional per set: rotation_with_pressure (positive | negative, checked against the sign
# of Γ), regulator_time_constant / regulator_dead_time / regulator_ramp_rate (the simulated
# regulator's lag, read by the simulator from the same set), provenance.  Your own FREE:
# a file of the same schema, given with --params PATH.yaml[:SET] (docs/experiments.md).
# The thesis mixes L = 11 cm (ch. 2-3 text, Sec. 6.1 samples "cut to 11 cm") and
# L = 12 cm (App. A scripts, Sec. 6.2 text): both variants are provided where it matters.

parameter_sets:

  thesis_sec3_2:
    description: >-
      40° FREE of the Sec. 3.2 root-locus / PID design, values as in App. A freesolver.m
      (L = 0.12 m there; the Sec. 3.2 text says 11 cm, see thesis_sec3_2_L11cm).
    winding_angle_deg: 40.0   # Sec. 3.2 "Γ = 40°"; App. A freesolver.m Gamma = (40)*pi/180
    length: 0.12              # App. A freesolver.m L = 0.12 (Sec. 3.2 text: L = 11 cm)
    radius: 0.007             # Sec. 3.2 "R = 0.7 cm"; App. A R = 0.007
    k_e: 10110.1              # App. A ke = 10110.1 (Sec. 3.2 text: 10110 N/m)
    k_t: 0.18557              # App. A freesolver.m / root-locus kt = 0.18557 (Sec. 2.2 Fig. 2.8-2.13: 0.18; not stated in Sec. 3.2 text)
    c_e: 5.0                  # Sec. 3.2 "c_e = 5 N.s/m"; App. A ce = 5
    c_t: 0.005                # Sec. 3.2 "c_t = 0.005 Nm.s/rad"; App. A ct = 0.005
    end_cap_mass: 0.028       # App. A m_l = 0.028
    end_cap_inertia: null     # App. A I_l = m_l*R^2
    external_force: null      # Sec. 3.2 "F_l = F_gravity"; App. A F_l = m_l*9.81
    external_moment: 0.0      # Sec. 3.2 "M_l = 0"
    gravity: 9.81             # App. A

  thesis_sec3_2_L11cm:
    description: >-
      Same as thesis_sec3_2 with L = 11 cm as written in the Sec. 3.2 text (and ch. 2).
    winding_angle_deg: 40.0   # Sec. 3.2
    length: 0.11              # Sec. 3.2 text "L = 11 cm"
    radius: 0.007             # Sec. 3.2 "R = 0.7 cm"
    k_e: 10110.1              # App. A ke = 10110.1 (text 10110 N/m)
    k_t: 0.18557              # App. A kt = 0.18557
    c_e: 5.0                  # Sec. 3.2
    c_t: 0.005                # Sec. 3.2
    end_cap_mass: 0.028       # App. A
    end_cap_inertia: null     # App. A I_l = m_l*R^2
    external_force: null      # Sec. 3.2 F_l = F_gravity
    external_moment: 0.0      # Sec. 3.2 M_l = 0
    gravity: 9.81             # App. A

  thesis_sec6_2_40deg:
    description: >-
      Measured 40° FREE of Sec. 6.1/6.2 (PID Fig. 6.16, trajectory Fig. 6.17); App. A PID.m
      uses Gamma = -40° (positive rotation with pressure).
    winding_angle_deg: -40.0  # App. A PID.m Gamma = (-40)*pi/180 (Sec. 6.2 "40° FREE")
    length: 0.12              # Sec. 6.2 "L = 12 cm"; App. A PID.m L = 0.12 (Sec. 6.1 samples cut to 11 cm)
    radius: 0.007             # Sec. 6.2 "R = 0.7 cm"; App. A R = 0.007
    k_e: 16478.0              # Sec. 6.2 / App. A PID.m ke = 16478 (Sec. 6.1 Fig. 6.8, averaged pressurised)
    k_t: 0.0862               # Sec. 6.2 / App. A PID.m kt = 0.0862 (text unit "N/rad" is a typo for N·m/rad)
    c_e: 0.34                 # Eq. (6.1) c_e = 0.34 N-s/m
    c_t: 3.97e-5              # Eq. (6.2) c_t = 0.0000397 Nm-s/rad
    end_cap_mass: 0.028       # App. A PID.m m_l = 0.028
    end_cap_inertia: null     # App. A PID.m I_l = m_l*R^2
    external_force: null      # Sec. 6.2 "F_l = F_gravity"; App. A F_l = m_l*9.81
    external_moment: 0.0      # Sec. 6.2 "M_l = 0"
    gravity: 9.81             # App. A

  thesis_sec2_2:
    description: >-
      Sec. 2.2 numerical tests (Figs. 2.8-2.13): Γ = -40°, L = 11 cm, k_e = 10110, k_t = 0.18.
    winding_angle_deg: -40.0  # Sec. 2.2 "Γ = -40°"
    length: 0.11              # Sec. 2.2 "L = 11 cm"
    radius: 0.007             # Sec. 2.2 "R = 0.7 cm"
    k_e: 10110.0              # Fig. 2.8-2.13 captions k_e = 10110 N/m
    k_t: 0.18                 # Fig. 2.8-2.13 captions k_t = 0.18 Nm/rad
    c_e: 5.0                  # Fig. 2.11/2.13 captions c_e = 5 N.s/m
    c_t: 0.005                # Fig. 2.11/2.13 captions c_t = 0.005 Nm.s/rad
    end_cap_mass: 0.028       # App. A
    end_cap_inertia: null     # App. A I_l = m_l*R^2
    external_force: null      # F_gravity (the thesis varies it per figure)
    external_moment: 0.0
    gravity: 9.81

  thesis_sec6_1_unpressurized_40deg:
    description: >-
      Stiffnesses of the *unpressurised* 40° FREE (Sec. 6.1, Fig. 6.7). The thesis found
      they do not predict pressurised behaviour (use thesis_sec6_2_40deg); kept for
      identification / comparison tools.
    winding_angle_deg: -40.0  # as thesis_sec6_2_40deg (same samples)
    length: 0.11              # Sec. 6.1 samples "cut to 11 cm lengths"
    radius: 0.007             # Sec. 6.2 "R = 0.7 cm"
    k_e: 600.0                # Sec. 6.1 "k_e = 600 N/m" (linear regression, Fig. 6.7)
    k_t: 0.018                # Sec. 6.1 "k_t = 0.018 Nm/rad"
    c_e: 0.34                 # Eq. (6.1)
    c_t: 3.97e-5              # Eq. (6.2)
    end_cap_mass: 0.028       # App. A
    end_cap_inertia: null     # App. A I_l = m_l*R^2
    external_force: null      # F_gravity
    external_moment: 0.0
    gravity: 9.81
