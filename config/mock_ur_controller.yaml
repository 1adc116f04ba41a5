# mock_ur_controller: the UR cell without a robot (ur_robot_driver's mock hardware with the
# scaled_joint_trajectory_controller). Executes scaled_joint_trajectory_controller/
# joint_trajectory (JTC rules, replacement, quintic/cubic/linear interpolation) and publishes
# joint_states. Started by bringup with `mock_controller: true` (config/bringup.yaml) and by
# `hacoll demo`; never on a real cell, where ur_robot_driver owns these topics.
# Keyed /**/mock_ur_controller: applies in any namespace (-r __ns:=/cell_a).
/**/mock_ur_controller:
  ros__parameters:
    scene_file: ''                   # '' = bundled config/scene.yaml: robot model (joints,
                                     # limits), tf_prefix and the tasks
    # tf_prefix: ''                  # unset = the scene's robot.tf_prefix
    publish_rate: 125.0              # Hz, joint_states (CB3 driver: 125)
    initial_positions: []            # rad, one per joint in the driver's order; [] = the
                                     # start of initial_task
    initial_task: ''                 # '' = the scene's first task (bundled: a_to_b); zeros
                                     # clipped into the limits when the scene has no task
    speed_scaling: 1.0               # [0, 1], the pendant's speed slider (0.5 = half speed,
                                     # 0 = paused); changeable at run time, published on
                                     # speed_scaling_factor
    start_tolerance: 0.05            # rad: a trajectory taking over at its first point must
                                     # start this close to the current state
    max_velocity: 3.141592653589793  # rad/s, capped by the model's limits (as stomp_planner)
    max_acceleration: 5.0            # rad/s^2, capped by the model's (ur_moveit_config: 5.0)
    log_throttle: 5.0                # s between rejection warnings
    queue_depth: 1000                # trajectory input queue (reliable, keep last): a burst
                                     # waits; what is lost anyway is counted (lost, WARN)
    max_points: 10000                # more points: refused (too_long) before decoding, so
                                     # that joint_states never stall on a huge message
    diagnostics_period: 1.0          # s, /diagnostics
