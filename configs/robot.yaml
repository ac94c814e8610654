# Super-Scout-like cart with a camera on a pan platform (paper, fig. 1).
# Geometry comes from the URDF, the single source of truth: Dx = 0.10 m (M, the
# wheel-axis middle, to the pan axis), a = 0.05 m and b = 0.02 m (camera offset in the
# pan frame), camera height 0.60 m, body radius 0.20 m, wheel radius 0.08 m, wheel
# separation 0.36 m. A key stated here must agree with it.
urdf: ../urdf/scout.urdf
limits:
  v_max: 0.5           # m/s
  omega_max: 1.0       # rad/s
  varpi_max: 2.0        # rad/s
  dv_max: 0.5          # m/s^2
  domega_max: 2.0      # rad/s^2
  dvarpi_max: 6.0      # rad/s^2 (light pan platform)
