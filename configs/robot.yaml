# Super-Scout-like cart with a camera on a pan platform (paper, fig. 1).
Dx: 0.10               # M (wheel-axis middle) to P (pan axis), m
a: 0.05                # camera offset along x_P, m
b: 0.02                # camera offset along y_P, m
camera_height: 0.60
body_radius: 0.20
wheel_radius: 0.08
wheel_separation: 0.36
limits:
  v_max: 0.5           # m/s
  omega_max: 1.0       # rad/s
  varpi_max: 2.0        # rad/s
  dv_max: 0.5          # m/s^2
  domega_max: 2.0      # rad/s^2
  dvarpi_max: 6.0      # rad/s^2 (light pan platform)
