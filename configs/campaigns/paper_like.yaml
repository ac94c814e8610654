# Section IV's mission, varied: two tall cylinders between the start and the target,
# the first near the start, the second past mid-way, both on the side the robot
# starts on (as in configs/scenarios/paper.yaml), more than 2 d+ apart.
name: paper_like
description: two cylinders between start and target, as in section IV
base: ../scenarios/paper.yaml
target:
  x: {uniform: [5.5, 6.5]}
  y: {uniform: [-0.5, 0.5]}
  yaw_offset: {uniform: [-0.25, 0.25]}
start:
  x: 0.0
  y: {uniform: [0.5, 1.5]}
  heading_offset: {uniform: [0.0, 0.3]}
  pan_offset: {uniform: [-0.05, 0.05]}
obstacles:
  - count: 1
    along: {uniform: [0.10, 0.30]}
    lateral: {uniform: [0.5, 0.9]}
    radius: {uniform: [0.20, 0.30]}
    height: 1.5
  - count: 1
    along: {uniform: [0.45, 0.62]}
    lateral: {uniform: [0.6, 1.1]}
    radius: {uniform: [0.30, 0.45]}
    height: 1.5
    gap_min: 1.45
noise:
  sonar_noise_m: {uniform: [0.005, 0.02]}
# heard through the sonar ring (paper.yaml's own mission takes each obstacle's exact model)
sonar: {model: ring}
