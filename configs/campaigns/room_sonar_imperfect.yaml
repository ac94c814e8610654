# The room family heard through a ring with every imperfection at once, drawn as
# clutter_sonar_imperfect draws them (the same ranges, around the ring's defaults:
# configs/scenarios, sensors.sonar; harness.scenario.SonarCfg). Walls and boxes are
# where a real ring fails most: a face seen past the cut-off gives no echo, so a
# narrower cut-off and dropouts leave long stretches of wall unheard.
name: room_sonar_imperfect
extends: room
description: the room heard through a ring with every imperfection at once
sonar:
  cutoff_deg: {uniform: [15.0, 30.0]}
  beam_deg: {uniform: [20.0, 30.0]}
  noise_per_m: {uniform: [0.0, 0.02]}
  groups: {choice: [1, 2, 4, 8]}
  fire_interval_s: {uniform: [0.02, 0.06]}
  dropout: {uniform: [0.0, 0.15]}
  crosstalk: {uniform: [0.0, 0.03]}
  multipath: {uniform: [0.0, 0.03]}
