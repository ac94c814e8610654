# The clutter family heard through a ring with every imperfection at once, each drawn
# around the ring's defaults (configs/scenarios: sensors.sonar, harness.scenario.SonarCfg):
# the specular cut-off and the cone's opening either side of theirs, range noise up to
# twice the data sheet's 1 %, the firing order from one group (all at once) to eight,
# and dropouts, crosstalk and multipath echoes that no data sheet rates (up to the
# levels of issue 31's measurement: 10 % dropouts, 2 % spurious echoes, and more).
name: clutter_sonar_imperfect
extends: clutter
description: clutter heard through a ring with every imperfection at once
sonar:
  cutoff_deg: {uniform: [15.0, 30.0]}
  beam_deg: {uniform: [20.0, 30.0]}
  noise_per_m: {uniform: [0.0, 0.02]}
  groups: {choice: [1, 2, 4, 8]}
  fire_interval_s: {uniform: [0.02, 0.06]}
  dropout: {uniform: [0.0, 0.15]}
  crosstalk: {uniform: [0.0, 0.03]}
  multipath: {uniform: [0.0, 0.03]}
