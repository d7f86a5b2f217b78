# CoGiRo: the 8-cable suspended robot of LIRMM / Tecnalia, with its measured geometry.
#
# Source: "Cable-Suspended Parallel Robot CoGiRo", description sheet dated May 23, 2016, Table I,
# as distributed with the CASPR toolbox (models/SCDM/spatial_manipulators/CoGiRo); measured in
# November 2015 with a laser tracker. Base frame on the ground at the centre of the workspace,
# z up. frame_anchors: where each cable enters its swivelling pulley; platform_anchors: centre of
# the swivel hoist ring, platform frame. Metres.
#
# Cable model (issue 11), from the same sheet: each cable enters a swivelling pulley of 100 mm
# diameter at its frame anchor (pulley_radii 0.05 m). ASSUMPTION: the swivel axes are vertical,
# the cables arriving from the winches below going up (+z); the sheet does not give the axes.
# The winches report motor angles (rad): drum radius 0.0675 m over a belt ratio of 3 gives
# position_scales 0.0225 m/rad. The cables are steel, cross-section A0 = 8.2051e-6 m^2, E quoted
# between 17 and 120 GPa: cable_stiffness E*A0 with E = 35 GPa (as Mahnke & Caverly take it),
# 287178.5 N. cdpr_dq.model.robot.CableRobot.point_model() gives the robot without these (point
# anchors, rigid cables, lengths in metres), as the forward-kinematics benchmarks use it.
#
# The frame anchors are nearly coplanar (z ~ 5.4 m), so the mirror image of the platform above
# that plane fits the cable lengths almost as well as the true pose: the workspace bounds (CASPR's
# joint bounds x in [-7, 7], y in [-5, 5], z in [0, 5] m) exclude it.
/**:
  ros__parameters:
    cable_names: [c1, c2, c3, c4, c5, c6, c7, c8]
    frame_anchors: [
      -7.1775, -5.4361, 5.3911,
      -7.4594, -5.1504, 5.3999,
      -7.3911, 5.1940, 5.3976,
      -7.1026, 5.4753, 5.4094,
      7.2398, 5.3759, 5.4093,
      7.5208, 5.0851, 5.4200,
      7.4461, -5.2539, 5.3874,
      7.1608, -5.5342, 5.3973]
    platform_anchors: [
      0.5032, -0.4928, 0.0,
      -0.5097, 0.3508, 0.9976,
      -0.5032, -0.2700, 0.0,
      0.4960, 0.3561, 0.9996,
      -0.5032, 0.4928, 0.0,
      0.4998, -0.3404, 0.9991,
      0.5021, 0.2750, -0.0007,
      -0.5045, -0.3463, 0.9976]
    characteristic_length: 1.0
    workspace_min: [-7.0, -5.0, 0.0]
    workspace_max: [7.0, 5.0, 5.0]
    # Dynamics (same sheet): platform mass, centre of mass and inertia about it (platform frame);
    # tension bounds as CASPR uses them (maximum from the sheet, 100 N minimum). The actuator
    # inertia is not published, so it is left out (massless winches).
    platform_mass: 91.058
    platform_com: [-0.034, -0.013, 0.264]
    platform_inertia: [
      36.598, -0.453, 3.012,
      -0.453, 35.982, -1.539,
      3.012, -1.539, 25.439]
    gravity: [0.0, 0.0, -9.81]
    min_tension: 100.0
    max_tension: 5000.0
    pulley_radii: [0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05]
    pulley_axes: [
      0.0, 0.0, 1.0,
      0.0, 0.0, 1.0,
      0.0, 0.0, 1.0,
      0.0, 0.0, 1.0,
      0.0, 0.0, 1.0,
      0.0, 0.0, 1.0,
      0.0, 0.0, 1.0,
      0.0, 0.0, 1.0]
    position_scales: [0.0225, 0.0225, 0.0225, 0.0225, 0.0225, 0.0225, 0.0225, 0.0225]
    cable_stiffness: [287178.5, 287178.5, 287178.5, 287178.5, 287178.5, 287178.5, 287178.5,
                      287178.5]
