# Named experiments (./free experiment NAME).  Times in s, angles in degrees here
# (converted to rad on the wire).  Thesis Sec. 6.2, Figs. 6.16-6.18.  Schema (every key,
# unit, default, range; your own files: ./free experiment PATH.yaml[:NAME]): docs/experiments.md
# Gains: the thesis's were designed on the continuous linear model at φ = 0 (Eq. 3.21).  The
# rotation gain grows ~4x towards the critical pressure and the loop also has the regulator's
# lag and the sampling, so the shipped gains are checked over each experiment's whole range with
# the default stand-ins (./free tune, free_control.tuning.robust: GM >= 2, PM >= 45° at every
# operating point).  The *_thesis variants keep the thesis's gains (docs/design.md, "Tuning").
fig6_16:
  aliases: [step-sequence, fig6.16]
  description: "PID step sequence of Fig. 6.16: 40° FREE (Γ=−40°, Sec. 6.2 parameters), set-points 50°, 20°, 80° held 3 s each"
  kind: steps
  params_set: thesis_sec6_2_40deg
  setpoints_deg: [50.0, 20.0, 80.0]
  hold: 3.0
  # 0..80° at 500 Hz with the default stand-ins: GM 5.7 (0°) .. 2.6 (80°), PM >= 86°
  controller: {kp: 5000.0, ki: 200000.0, kd: 0.0}
fig6_16_thesis:
  aliases: [fig6.16-thesis]
  description: "Fig. 6.16 with the thesis's gains K_p=10342, K_i=94803 (stable with the default stand-ins, but GM only 1.3 at 80°; unstable at 70-80° with the ideal regulator at 500 Hz)"
  kind: steps
  params_set: thesis_sec6_2_40deg
  setpoints_deg: [50.0, 20.0, 80.0]
  hold: 3.0
  controller: {kp: 10342.0, ki: 94803.0, kd: 0.0}
fig6_17:
  aliases: [trajectory, fig6.17]
  description: "Cubic trajectory following of Fig. 6.17: 40°, 10°, 70°, 1.5 s cubic moves every 3 s"
  kind: trajectory
  params_set: thesis_sec6_2_40deg
  setpoints_deg: [40.0, 10.0, 70.0]
  hold: 3.0
  move_time: 1.5
  # 0..70° at 500 Hz with the default stand-ins: GM 5.6 (0°) .. 2.8 (70°), PM >= 78°
  controller: {kp: 5000.0, ki: 300000.0, kd: 0.0}
fig6_17_thesis_ideal:
  aliases: [fig6.17-thesis-ideal]
  description: "Fig. 6.17 with the thesis's gains K_p=17237, K_i=603290 on ideal stand-ins (exact IMU, instant regulator), as the thesis simulated it; with the default BNO055 + regulator lag these gains are unstable at 70° (the hold oscillates at ~34 Hz with growing amplitude)"
  kind: trajectory
  params_set: thesis_sec6_2_40deg
  setpoints_deg: [40.0, 10.0, 70.0]
  hold: 3.0
  move_time: 1.5
  # only stable for control periods below ~1.06 ms on the Sec. 6.2 plant, and at 70° barely
  # (PM 0.2°) even then; the thesis simulated in continuous time
  rate: 2000.0
  simulator: {imu_profile: ideal, regulator_profile: ideal}
  controller: {kp: 17237.0, ki: 603290.0, kd: 0.0}
fig6_18:
  aliases: [step-sequence-kd, fig6.18]
  description: "Fig. 6.18: the Fig. 6.16 steps with K_p=17237, K_i=603290 and derivative K_d=1723.7"
  kind: steps
  params_set: thesis_sec6_2_40deg
  setpoints_deg: [50.0, 20.0, 80.0]
  hold: 3.0
  rate: 2000.0   # with K_d the sampled loop needs a period below ~0.62 ms
  # the thesis's gains: stable over 0..80° with the default stand-ins (the regulator lag damps
  # the torsional mode) but with little margin (GM 1.2-1.7; the gain crosses 1 at the torsional
  # resonance ~66 Hz, PM 1-4°); unstable at 60-80° with the ideal regulator
  controller: {kp: 17237.0, ki: 603290.0, kd: 1723.7}
sweep:
  aliases: [static-sweep, pressure-sweep]
  description: "Static pressure sweep (Sec. 6.1, Figs. 6.1-6.5), open loop: 0 → 5 psi → 0 in 1 psi steps, 2 s holds, twice; mean ± std per level, up/down"
  kind: sweep
  params_set: thesis_sec6_2_40deg
  # The Sec. 6.2 parameter set has no static equilibrium above ~7.0 psi (free_sim.model.
  # critical_pressure: the fibres unwind, Eq. 2.2, and the rotation runs away; the simulator
  # then vents like a burst FREE).  The rotation gain grows ~4x towards it (12°/psi at 0,
  # ~48°/psi at 6 psi), so keep the simulated sweep at or below ~6 psi; the runner refuses
  # a p_max without an equilibrium.  The thesis swept its rig FREEs to 10 psi
  # (--set sweep.p_max_psi=10 with another parameter set / on the rig).
  p_max_psi: 5.0
  n_steps: 5
  hold: 2.0            # s per level; the 40° FREE settles in ~0.5 s (τ = 2I/c_t ≈ 70 ms rotation, 165 ms axial)
  repeats: 2           # up-down cycles: std across repetitions, as the thesis's error bars
  settle_fraction: 0.5 # statistics over the second half of each hold
  rate: 100.0          # Hz: a static experiment needs no kHz loop (100 Hz = the BNO055/Razor output rate)
