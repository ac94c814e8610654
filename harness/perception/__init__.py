"""From what the sensors give to what the controller needs.

- ``target``: the 4 target points from a camera image, each the centre of its own
  ArUco marker (``harness.board``), and their depths (PnP of the planar board).
- ``occluder``: the occluding object's borders Y_obs−, Y_obs+ and depths from a
  linear depth image, as an RGB-D camera gives them.
- ``sonar_fit``, ``sonar_objects``, ``tracker``: the local obstacle model of
  section III-C (d_av, the normal at Q, curvature radius, σ) from the ultrasonic
  ring's ranges, each obstacle tracked through the odometry.
- ``pipeline``: ``Perception``, what the loop runs on each observation, returning a
  ``Percept`` and the controller's input.

The sensors' models (camera intrinsics, the ring's layout and beam model) are in
``harness.sensors``, below this package: drivers use them without perception.
"""

from harness.perception.occluder import depths_at, occluder_from_depth, target_depth_from_image
from harness.perception.pipeline import Percept, Perception, control_input, passed_through, perceive
from harness.perception.sonar_fit import CirclePrior
from harness.perception.sonar_objects import SonarEstimate, SonarObject, obstacle_from_sonar
from harness.perception.target import TargetDetector
from harness.perception.tracker import ObstacleTracker

__all__ = ["CirclePrior", "ObstacleTracker", "Percept", "Perception", "SonarEstimate", "SonarObject",
           "TargetDetector", "control_input", "depths_at", "obstacle_from_sonar", "occluder_from_depth",
           "passed_through", "perceive", "target_depth_from_image"]
