# The paper mission (paper.yaml) as the physical robot runs it: the obstacles heard
# through the sonar ring (its fit and tracker) instead of their exact models. The
# robot's service runs it with `--control occluders=sonar`: its camera gives no depth,
# so the occluder of eq. 8-13 comes from the ring's tracked obstacles projected into
# the image, and all three of the paper's controllers run (docs/guide-robot.md).
name: paper_robot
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
sensors: {sonar: {model: ring}}
