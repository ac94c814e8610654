# The room of room.yaml (8.5 m × 5 m, the target on its far wall) furnished: a cabinet,
# a table-high crate and a column on the way. The walls are thin boxes the sonar ring
# hears face on and loses at a glance.
name: room_furnished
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
obstacles:
  - {x: 4.6, y: 1.2, radius: 0.2, height: 1.5}
boxes:
  # the walls: inner faces at x = -1.0 and 7.5, y = -2.5 and 2.5
  - {x: 3.25, y: -2.55, yaw: 0.0, size_x: 8.7, size_y: 0.1, height: 1.2}
  - {x: 3.25, y: 2.55, yaw: 0.0, size_x: 8.7, size_y: 0.1, height: 1.2}
  - {x: -1.05, y: 0.0, yaw: 0.0, size_x: 0.1, size_y: 5.0, height: 1.2}
  - {x: 7.55, y: 0.0, yaw: 0.0, size_x: 0.1, size_y: 5.0, height: 1.2}
  # furniture: a cabinet and a table-high crate on the way
  - {x: 2.2, y: 0.2, yaw: 0.3, size_x: 0.8, size_y: 0.45, height: 0.9}
  - {x: 3.8, y: -1.3, yaw: -0.2, size_x: 0.6, size_y: 0.6, height: 0.75}
