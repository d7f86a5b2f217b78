"""
Names of the parameters each cdpr_dq node declares, importable without rclpy.

A robot file is a ROS 2 parameter file, and one file may also hold a node's other parameters
(config/fk_node.yaml keeps the solver settings beside the geometry, cogiro.yaml the dynamics),
so the robot loader and the nodes warn only about keys that no cdpr_dq node reads: the ones
outside :data:`KNOWN_PARAMETERS`.  The node modules' ``ParameterSpec`` tables are the
definitions; test/test_parameter_names.py fails when these names and those tables disagree.
"""

GEOMETRY = ('cable_names', 'frame_anchors', 'platform_anchors', 'length_offsets',
            'characteristic_length', 'workspace_min', 'workspace_max', 'pulley_radii',
            'pulley_axes', 'position_scales', 'cable_stiffness')
"""Robot geometry (``cdpr_dq.nodes.params.ROBOT_PARAMETERS``), read by every node."""
DYNAMICS = ('platform_mass', 'platform_inertia', 'platform_com', 'actuator_inertia', 'gravity',
            'min_tension', 'max_tension')
"""Mass properties and tension bounds (``cdpr_dq.nodes.dynamics_parameters``)."""

NODE_PARAMETERS = {
    'cdpr_fk': GEOMETRY + (
        'tolerance', 'max_iterations', 'residual_threshold', 'cable_length_stddev',
        'cable_velocity_stddev', 'twist_source', 'fault_isolation',
        'fault_false_alarm_probability', 'fault_hold_s', 'input_reliable', 'world_frame',
        'platform_frame', 'spin_wait_s', 'publish_markers', 'markers_rate_hz', 'publish_tf',
        'initial_pose') + DYNAMICS,
    'cdpr_sim': GEOMETRY + (
        'rate', 'length_noise', 'velocity_noise', 'seed', 'time_constant', 'dynamics',
        'initial_pose', 'publish_efforts', 'publish_markers', 'markers_rate_hz',
        'world_frame',
        'platform_frame') + DYNAMICS,
    'cdpr_trajectory': (
        'waypoints_file', 'autostart', 'rate', 'mode', 'boundary', 'ramp', 'start_from_current',
        'frame_id', 'child_frame_id', 'planned_path_samples', 'publish_cable_setpoints',
        'publish_tensions', 'min_cable_length', 'max_cable_length',
        'max_waypoints') + GEOMETRY + DYNAMICS,
}
"""Every parameter of each node, by node name, in declaration order."""

ROS_PARAMETERS = ('use_sim_time', 'start_type_description_service', 'qos_overrides')
"""Parameters rclpy declares on every node itself, and the QoS overrides section."""

KNOWN_PARAMETERS = frozenset(ROS_PARAMETERS).union(*NODE_PARAMETERS.values())
"""Every key a cdpr_dq parameter file may hold without a warning."""
