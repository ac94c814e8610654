# configs/scenarios/room.yaml furnished: one to three furniture-sized boxes (cabinets,
# crates, tables) and up to two cylinders (columns, bins) between the start near the
# back wall and the target on the far wall, more than 0.8 m apart. The walls are the
# base scenario's; the ring hears them face on and loses them at a glance.
name: room
description: a room with walls, furniture-sized boxes and cylinders, the target on the far wall
base: ../scenarios/room.yaml
target:
  x: 7.42                                 # 8 cm in front of the far wall
  y: {uniform: [-1.5, 1.5]}
  yaw: 3.141592653589793                  # on the wall: facing into the room
start:
  x: {uniform: [-0.2, 0.6]}
  y: {uniform: [-1.6, 1.6]}
  heading_offset: {uniform: [-0.5, 0.5]}  # rad, θ − bearing of the target
  pan_offset: {uniform: [-0.15, 0.15]}    # rad, θ_pl − bearing of the target
obstacles:
  - count: {choice: [1, 2, 3]}
    shape: box
    placement: segment
    along: {uniform: [0.15, 0.75]}        # fraction of the start→target segment
    lateral: {uniform: [-1.5, 1.5]}       # m, to its left
    size_x: {uniform: [0.4, 1.2]}
    size_y: {uniform: [0.3, 0.6]}
    yaw: {uniform: [-1.57, 1.57]}         # rad, against the start→target direction
    height: {choice: [0.45, 0.75, 0.9, 1.2]}
    gap_min: 0.8
  - count: {choice: [0, 1, 2]}
    placement: segment
    along: {uniform: [0.15, 0.75]}
    lateral: {uniform: [-1.5, 1.5]}
    radius: {uniform: [0.1, 0.3]}
    height: {choice: [0.4, 1.5]}
    gap_min: 0.8
noise:
  pixel_noise_px: {uniform: [0.0, 0.5]}
  sonar_noise_m: {uniform: [0.005, 0.02]}
