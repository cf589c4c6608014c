# Named experiments (./free experiment NAME).  Times in s, angles in degrees here
# (converted to rad on the wire).  Thesis Sec. 6.2, Figs. 6.16-6.18.
fig6_16:
  aliases: [step-sequence, fig6.16]
  description: "PID step sequence of Fig. 6.16: 40° FREE (Γ=−40°, Sec. 6.2 parameters), set-points 50°, 20°, 80° held 3 s each"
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
  # These gains are only stable for control periods below ~1.06 ms on the Sec. 6.2 plant
  # (sampled-loop analysis in free_control.tuning; the thesis simulated in continuous time).
  rate: 2000.0
  controller: {kp: 17237.0, ki: 603290.0, kd: 0.0}
fig6_18:
  aliases: [step-sequence-kd, fig6.18]
  description: "Fig. 6.18: the Fig. 6.16 steps with K_p=17237, K_i=603290 and derivative K_d=1723.7"
  kind: steps
  params_set: thesis_sec6_2_40deg
  setpoints_deg: [50.0, 20.0, 80.0]
  hold: 3.0
  rate: 2000.0   # with K_d the sampled loop needs a period below ~0.62 ms
  controller: {kp: 17237.0, ki: 603290.0, kd: 1723.7}
