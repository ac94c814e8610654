# The paper mission (paper.yaml) with two periods of dead time between the sensors and
# the motors, and the HIL motor node's velocity loop: the shipped controller (no
# compensation) passes the obstacles with 13 cm of clearance; with --control
# dead_time_s=0.3, 18 cm (17 without dead time; docs/impairments.md).
name: paper_dead_time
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
impairments:
  timing: {dead_time_s: 0.3}
  actuators:
    motor: {}                  # the HIL motor node's: τ 10 ms, 25 and 12 rad/s²
# as paper.yaml: each obstacle's exact model (no sonar ring)
sensors: {sonar: {model: exact}}
