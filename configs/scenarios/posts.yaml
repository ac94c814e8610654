# Three thin posts among which the robot must pass: avoiding them (eq. 14-17) turns the
# base so that the target leaves the image or hides behind a post, whatever the pan
# does. The occlusion cannot be avoided, so this mission is outside the paper's scope:
# it succeeds only with `occlusion: accept` or `both` (controller.yaml; docs/reference.md,
# "Occlusions"), where the servoing carries on with the hidden points estimated. With
# the paper's `avoid` the robot stops when the target is lost and the run fails.
name: posts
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
  - {x: 2.281, y: 0.991, radius: 0.07, height: 1.5}
  - {x: 2.788, y: -0.168, radius: 0.081, height: 1.5}
  - {x: 3.293, y: 0.014, radius: 0.079, height: 1.5}
# the estimation of hidden points on each obstacle's exact model (no sonar ring)
sensors: {sonar: {model: exact}}
