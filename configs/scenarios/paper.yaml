# The mission of the paper's section IV: two cylindrical obstacles between the robot
# and the target. Placement from `python -m harness.tools.placement` (see docs/reference.md, "The paper
# mission"), with the shared gains of configs/controller.yaml.
name: paper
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
  - {x: 3.5, y: 1.25, radius: 0.40, height: 1.5}
# the paper's idealised mission: every obstacle's exact model, no sonar ring (the
# other scenarios hear obstacles through the ring, the sonar fit and the tracker)
sensors: {sonar: {model: exact}}
