# fk_node (node cdpr_fk) on the shipped lab robot: every parameter with its default.
#
#   ros2 run cdpr_dq fk_node --ros-args --params-file config/fk_node.yaml
#
# The geometry below is config/lab_frame.yaml's (a test checks that they agree); to run on
# another robot, pass its geometry file instead (`--params-file config/cogiro.yaml`) and,
# after it, a file with only the settings you change. Geometry is read-only at run time; the
# solver settings (tolerance .. fault_hold_s) can be changed with `ros2 param set`.
cdpr_fk:
  ros__parameters:
    # Robot geometry (read-only): lab_frame, 8 crossed cables in a 4 x 3 x 2.5 m frame.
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
    # Solver settings (changeable at run time).
    tolerance: 1.0e-10          # Newton-Raphson stop: size (eq. 11) of the step
    max_iterations: 30          # iteration cap per solve
    residual_threshold: 0.01    # m, RMS length residual above which a pose is not published
    cable_length_stddev: 0.001  # m, sigma of a measured length (pose covariance)
    cable_velocity_stddev: 0.001  # m/s, sigma of a measured length rate (twist covariance)
    twist_source: auto          # auto | velocity | poses
    fault_isolation: true       # exclude the one cable (two with 9+) whose length disagrees
    fault_false_alarm_probability: 1.0e-9  # per message, of the fault test on noise alone
    fault_hold_s: 1.0           # s, an exclusion this long is a persistent fault (ERROR)
    # Interface (read-only).
    input_reliable: false       # true: reliable QoS on cable_states instead of sensor data
    world_frame: world
    platform_frame: platform
    publish_markers: true       # RViz markers of the robot on markers
    markers_rate_hz: 30.0       # Hz, largest rate of the markers
    publish_tf: true            # world_frame -> platform_frame on /tf (needs tf2_ros)
    spin_wait_s: 0.0            # s, poll cable_states this long before sleeping (costs a core)
    initial_pose: []            # [x, y, z, qx, qy, qz, qw]: first solve from there; []: cold start
