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
    # Dynamics (design values, not measured): a 2.5 kg platform, inertia of a uniform 0.3 m cube
    # (m s^2 / 6) about its centre, which is the platform origin; winches with a rotor inertia of
    # 1e-4 kg m^2 on a 3 cm drum act on the cable like 0.11 kg each (J / r^2); tensions kept
    # between 5 N (taut) and 300 N.
    platform_mass: 2.5
    platform_com: [0.0, 0.0, 0.0]
    platform_inertia: [
      0.0375, 0.0, 0.0,
      0.0, 0.0375, 0.0,
      0.0, 0.0, 0.0375]
    actuator_inertia: [0.11, 0.11, 0.11, 0.11, 0.11, 0.11, 0.11, 0.11]
    gravity: [0.0, 0.0, -9.81]
    min_tension: 5.0
    max_tension: 300.0
