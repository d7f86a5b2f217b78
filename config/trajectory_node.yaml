# trajectory_node (node cdpr_trajectory): every parameter, at its default except
# waypoints_file (default: none) and publish_cable_setpoints (default: false), so that it runs
# the demo tour on the lab robot and publishes its cable setpoints.
#
#   ros2 run cdpr_dq trajectory_node --ros-args --params-file config/lab_frame.yaml \
#       --params-file config/trajectory_node.yaml
#
# The robot geometry (cable_names, frame_anchors, platform_anchors, ...) is read from a robot
# file such as config/lab_frame.yaml (its `/**` section applies to this node too); it is only
# needed for publish_cable_setpoints and the cable length limits. A relative waypoints_file that
# does not exist from the working directory is looked up in the package's config/ (checkout or
# installed share/cdpr_dq/config). All parameters are read-only (fixed at start-up).
cdpr_trajectory:
  ros__parameters:
    waypoints_file: waypoints/demo.yaml  # shipped config/waypoints/demo.yaml, or any path
    autostart: true             # run the file's trajectory at start-up (false: wait for start)
    rate: 200.0                 # Hz, pose_setpoint / twist_setpoint / cable_setpoints
    mode: separate              # separate | dual_quaternion | screw
    boundary: natural           # natural | zero_velocity (cubic spline end condition)
    ramp: true                  # start and end at rest (paper eq. 38-40)
    start_from_current: false   # begin each new trajectory at the current setpoint
    frame_id: world             # frame of pose_setpoint, planned_path and incoming waypoints
    child_frame_id: platform    # frame of twist_setpoint (body twist)
    planned_path_samples: 200   # poses per planned_path message
    publish_cable_setpoints: true  # cable_setpoints JointState (needs the robot geometry)
    min_cable_length: 0.0       # m, 0: no limit
    max_cable_length: 0.0       # m, 0: no limit
