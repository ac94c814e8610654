%YAML 1.2
---
# The robot camera's calibration (OpenCV FileStorage, as OpenCV's calibration tools
# write it). --driver robot takes the run's intrinsics from here, not from the
# scenario. These values are the nominal 640x480 camera of configs/scenarios/*.yaml:
# replace them with the calibration of the robot's own camera.
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 500., 0., 320., 0., 500., 240., 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0., 0., 0., 0., 0. ]
