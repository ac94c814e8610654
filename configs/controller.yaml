# One set of gains for every shipped scenario (never tuned per scenario).
lambda_vs: 0.3
lambda_oa: 0.3
lambda_ob: 0.8
beta_oa: 0.02
beta_ob: 0.1
k: 0.5
v_r: 0.2
D_minus: 40.0          # px (paper, section IV)
D_0: 60.0
D_plus: 75.0
d_minus: 0.45          # m (paper, section IV)
d_0: 0.55
d_plus: 0.70
interaction: desired
leave_tolerance: 0.05  # rad, |θ_pl − θ| that counts as θ = θ_pl
d_occ_min_px: 1.0      # e_occ saturation
# The clutter extension (docs/reference.md, "Clutter"): `paper` is the paper's law (with the
# supervisor's two safety readings, in both modes); `barrier` adds, after eq. 18, a
# barrier on every obstacle within d+ (ḋ_i ≥ −γ (d_i − d_safe)) and the blocked stop.
clutter: barrier
d_safe: 0.36           # m from M: the footprint reaches 0.26 m
d_safe_echo: 0.335     # m from M: the same barrier on the sonar's echoes (0.26 m + 7.5 cm)
barrier_gamma: 2.0     # 1/s (γ·Ts < 1)
blocked_after_s: 5.0   # s the barrier may hold the base still before the run ends blocked
# Occlusion (docs/reference.md, "Occlusions"): `avoid` is the paper alone (eq. 8-13, μ_oa; a
# hidden point stops the robot); `accept` drops the occlusion avoidance and servoes on
# estimated points while they are hidden; `both` (shipped) is the paper's law while
# every point is seen, the same trace as `avoid` on the missions where the paper's
# assumption holds, and estimates the points the avoidance could not keep in sight.
occlusion: both
estimator: rk4             # euler | rk4 | abm | bdf (harness.control.estimation)
max_estimate_age_s: 20.0   # s: an older estimate stops the robot (stopped_by: target_lost)
reanchor_warn_px: 10.0     # px: a larger estimate-to-measurement jump is listed in summary.json
# Dead-time compensation (harness.control.predictor): the controller acts on the state
# predicted this far ahead of the sensors' reading. 0: none (the paper's law). On the
# robot, set it to the measured delay from image capture to the motors' response.
dead_time_s: 0.0
# Deadband compensation (harness.control.deadband): the motion a wheel or pan shaft is
# asked for below it (rad/s) is sent in whole periods at it, its mean the request, so
# stiction does not stop the robot short of the goal. 0: none (the paper's law).
motor_deadband: 0.0
# eq. 5's C = L_red⁺ as the damped least-squares inverse (L_redᵀ L_red + μ² I)⁻¹ L_redᵀ,
# μ = vs_damping: less of the pixel noise along L_red's weakest direction (lateral
# translation against rotation) reaches the command, and that direction converges more
# slowly. 0: L_red⁺ (the paper); the robot_like families leave it at 0 (docs/impairments.md).
vs_damping: 0.0
# Pan backlash compensation (harness.control.backlash): the pan's play (rad), sent on
# top of the pan's command each time it reverses. 0: none (the paper's law).
pan_backlash: 0.0
# s* (eq. 2): `model` projects the target at the desired pose through camera.yaml's
# intrinsics (the paper); `taught` is what the camera measures there, as a robot's s*
# is taught by showing it the goal: the servo then ends at the desired pose whatever the
# calibration's error. Simulated backends only (the camera's impairments block).
desired_features: model
# The occluder of eq. 8-13 (its borders Y_obs-, Y_obs+ and their depths): `depth` finds it in
# the depth image (an RGB-D camera; the geometric backends give it exactly); `sonar`
# projects the sonar ring's tracked obstacles into the image through the camera's pose
# on the base (harness.perception.sonar_occluder), for a camera without depth; it needs
# the ring (sensors.sonar.model: ring). The robot's service runs `sonar` (--control
# occluders=sonar): there is no depth image there, and with `depth` no occluder.
occluders: depth
