# One obstacle on the way, out of the camera's line of sight: μ_ob alone.
name: obstacle_only
seed: 0
driver: kinematic
Ts: 0.15
duration: 120.0
robot: ../robot.yaml
control: ../controller.yaml
camera: {fx: 500.0, fy: 500.0, cx: 320.0, cy: 240.0, width: 640, height: 480}
target: {position: [6.0, 0.0, 0.70], yaw: 3.141592653589793, size: 0.30}
desired: {distance: 1.0, lateral: 0.0}
start: {x: 0.0, y: 1.0, theta: 0.0, pan: -0.16}
obstacles:
  - {x: 1.0, y: 1.5, radius: 0.25, height: 1.5}
# one controller alone, on each obstacle's exact model (no sonar ring: the ring's fit
# is qualified by the campaigns)
sensors: {sonar: {model: exact}}
