# A room of 8.5 m × 5 m with the target on its far wall, and nothing else: the walls
# are thin boxes the sonar ring hears face on and loses at a glance. The board hangs
# 8 cm in front of the wall on its post. The `room` family (configs/campaigns) furnishes
# it; room_furnished.yaml is one furnished mission.
name: room
seed: 0
driver: kinematic
Ts: 0.15
duration: 150.0
robot: ../robot.yaml
control: ../controller.yaml
camera: {fx: 500.0, fy: 500.0, cx: 320.0, cy: 240.0, width: 640, height: 480}
target: {position: [7.42, 0.3, 0.70], yaw: 3.141592653589793, size: 0.30}
desired: {distance: 1.0, lateral: 0.0}
start: {x: 0.0, y: -0.6, theta: 0.1, pan: 0.0}
boxes:
  # the walls: inner faces at x = -1.0 and 7.5, y = -2.5 and 2.5
  - {x: 3.25, y: -2.55, yaw: 0.0, size_x: 8.7, size_y: 0.1, height: 1.2}
  - {x: 3.25, y: 2.55, yaw: 0.0, size_x: 8.7, size_y: 0.1, height: 1.2}
  - {x: -1.05, y: 0.0, yaw: 0.0, size_x: 0.1, size_y: 5.0, height: 1.2}
  - {x: 7.55, y: 0.0, yaw: 0.0, size_x: 0.1, size_y: 5.0, height: 1.2}
