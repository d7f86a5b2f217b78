# lab_pulleys: the lab robot of lab_frame.yaml as it would be built with real winches, the
# second demo case (cdpr-dq demo --params config/lab_pulleys.yaml).
#
# Same frame, platform, workspace and mass properties as lab_frame.yaml (see there). Each cable
# enters a swivelling pulley of 2 cm radius at its frame anchor: the upper cables come up the
# posts from winches on the floor (swivel axes +z), the lower ones down the posts from winches
# at the top (-z). The winches report drum angles (rad) on drums of 3 cm radius
# (position_scales 0.03 m/rad). The cables are a compliant polymer rope of E*A = 50 kN, so that
# the stretch under the 5-300 N tensions (0.25-15 mm over 2.5 m) is well above the 0.2 mm noise
# of the demo: with no tension sensors (sim_node publish_efforts: false), fk_node solves the
# elasto-geometric forward kinematics, the pose and the tensions together.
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
    pulley_radii: [0.02, 0.02, 0.02, 0.02, 0.02, 0.02, 0.02, 0.02]
    pulley_axes: [
      0.0, 0.0, 1.0,
      0.0, 0.0, 1.0,
      0.0, 0.0, 1.0,
      0.0, 0.0, 1.0,
      0.0, 0.0, -1.0,
      0.0, 0.0, -1.0,
      0.0, 0.0, -1.0,
      0.0, 0.0, -1.0]
    position_scales: [0.03, 0.03, 0.03, 0.03, 0.03, 0.03, 0.03, 0.03]
    cable_stiffness: [50000.0, 50000.0, 50000.0, 50000.0, 50000.0, 50000.0, 50000.0, 50000.0]
