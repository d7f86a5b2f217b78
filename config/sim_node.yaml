# sim_node (node cdpr_sim): every parameter, at its default except length_noise and
# velocity_noise, which are the demo's (cdpr-dq demo, demo.launch.py).
#
#   ros2 run cdpr_dq sim_node --ros-args --params-file config/lab_frame.yaml \
#       --params-file config/sim_node.yaml
#
# The robot geometry and, with dynamics: true, the mass properties come from a robot file such
# as config/lab_frame.yaml (its `/**` section applies to this node too). The node follows
# pose_setpoint and publishes cable_states, the truth on true_pose and true_twist, and RViz
# markers of the true robot on markers. All parameters are read-only (fixed at start-up).
cdpr_sim:
  ros__parameters:
    rate: 100.0                 # Hz, cable_states, true_pose and true_twist
    length_noise: 0.0002        # m, sigma of the Gaussian noise on the cable lengths
    velocity_noise: 0.001       # m/s, sigma of the noise on the length rates
    seed: -1                    # noise seed; -1: fresh entropy
    time_constant: 0.0          # s, first-order lag behind the setpoint (0: follows it exactly)
    dynamics: false             # true: forward dynamics under controlled cable tensions
    initial_pose: []            # [x, y, z, qx, qy, qz, qw]; [] (unset): workspace centre, level
    publish_efforts: false      # true: the true cable tensions (N) in cable_states.effort
    publish_markers: true       # RViz markers of the true robot on markers (true_* namespaces)
    markers_rate_hz: 30.0       # Hz, largest rate of the markers
    world_frame: world          # frame_id of true_pose and the markers
    platform_frame: platform    # frame_id of true_twist
