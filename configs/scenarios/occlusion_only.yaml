# An occluder near the line of sight, away from the robot's path: μ_oa alone.
# μ_oa peaks at 0.81 here; no searched placement (about 14,000 runs) brought it to
# 1 with μ_ob = 0, and docs/reference.md, "The paper mission", explains why.
name: occlusion_only
seed: 0
driver: kinematic
Ts: 0.15
duration: 120.0
robot: ../robot.yaml
control: ../controller.yaml
camera: {fx: 500.0, fy: 500.0, cx: 320.0, cy: 240.0, width: 640, height: 480}
target: {position: [6.0, 0.0, 0.70], yaw: 3.141592653589793, size: 0.30}
desired: {distance: 1.0, lateral: 0.0}
start: {x: 0.0, y: 2.5, theta: -0.45, pan: 0.055}
obstacles:
  - {x: 4.25, y: 1.5, radius: 0.25, height: 1.5}
# one controller alone, on each obstacle's exact model (no sonar ring: the ring's fit
# is qualified by the campaigns)
sensors: {sonar: {model: exact}}
