# lab_frame: a lab-scale, fully constrained 8-cable robot (the default for demos and tests).
#
# Frame: 4 m (x) x 3 m (y) x 2.5 m (z), world origin on the floor at the centre, z up.
# Cables c1-c4 leave the four top corners of the frame (z = 2.5 m), c5-c8 the four floor corners
# (z = 0). The platform is a 0.3 m cube; every cable is attached to the platform corner diagonally
# opposite its frame corner in x or y (crossed cables), upper cables to the top face, lower cables
# to the bottom face. Over the workspace below, with orientations up to +-20 deg per Euler angle,
# cond(Lambda) stays between about 5 and 11 and almost every pose admits strictly positive
# tensions with zero external wrench (checked by linear programming when designing it).
/**:
  ros__parameters:
    cable_names: [c1, c2, c3, c4, c5, c6, c7, c8]
    frame_anchors: [
      2.0, 1.5, 2.5,
      -2.0, 1.5, 2.5,
      -2.0, -1.5, 2.5,
      2.0, -1.5, 2.5,
      2.0, 1.5, 0.0,
      -2.0, 1.5, 0.0,
      -2.0, -1.5, 0.0,
      2.0, -1.5, 0.0]
    platform_anchors: [
      -0.15, -0.15, 0.15,
      0.15, -0.15, 0.15,
      -0.15, 0.15, 0.15,
      0.15, 0.15, 0.15,
      0.15, -0.15, -0.15,
      -0.15, -0.15, -0.15,
      0.15, 0.15, -0.15,
      -0.15, 0.15, -0.15]
    length_offsets: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    characteristic_length: 0.3
    workspace_min: [-1.2, -0.8, 0.6]
    workspace_max: [1.2, 0.8, 1.9]
