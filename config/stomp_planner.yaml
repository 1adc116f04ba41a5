# stomp_planner: human-aware STOMP (or the RRT baseline) for the UR arm. Interface, message
# layouts and client examples: docs/planner_interface.md. Read-only parameters take effect at
# start; the others can be changed at run time (`ros2 param set /stomp_planner mode rrt`) and
# are validated (a bad value is refused with the reason).
# Keyed /**/stomp_planner: applies in any namespace (-r __ns:=/cell_a); a plain key would not.
/**/stomp_planner:
  ros__parameters:
    autostart: true                  # lifecycle node: configure + activate at start (bringup starts it
                                     # with autostart:=false and drives ~/change_state)
    # -- start-up (read-only) --
    scene_file: ''                   # '' = bundled config/scene.yaml (frame, obstacles, base pose)
    robot_model: ''                  # '' = scene robot.model | ur5e | ur3 | ur5 | ur10 | panda |
                                     # /path/to/robot.urdf | topic (wait for robot_description)
                                     # (joints, names and limits all come from the model)
    # tf_prefix defaults to the scene's robot.tf_prefix; set it here to override
    planner_config: ''               # PlannerOptions YAML for the options not listed here
    # Topics (relative: human/costmap_grid - the hacoll_grid=1 map of costmap_publisher, the old
    # dense human/costmap cloud is read too when remapped there -, joint_states,
    # robot_description and, with execute, the UR driver's
    # scaled_joint_trajectory_controller/joint_trajectory) are renamed by remapping, e.g.
    # -r scaled_joint_trajectory_controller/joint_trajectory:=/my_controller/joint_trajectory
    # (the old *_topic parameters are deprecated).
    # -- run time --
    mode: occ_sdf                    # occ | occ_sdf (STOMP in the received map) | rrt (baseline)
    seed: 0                          # numpy Generator seed of each request (OMPL: once per
                                     # process); < 0: fresh entropy
    execute: false                   # also send successful trajectories to the controller
    stamp_trajectories: false        # false: header.stamp 0 = start on arrival
    max_velocity: 3.141592653589793  # rad/s, UR limit pi (lower model limits apply per joint)
    max_acceleration: 5.0            # rad/s^2 (ur_moveit_config's conservative value; capped
                                     # per joint by the model's)
    num_waypoints: 30                # W (the paper: 30)
    # STOMP limits: 0 / -1 / -1 = the planner config's (planner_config; '' = the built-in
    # defaults, config/planner.yaml's: 18 / 6 / 0.001); any other value overrides it
    max_iterations: 0                # STOMP iteration limit (>= 1), 0 = from the planner config
    min_iterations: -1               # before the convergence test (= max_iterations: no early
                                     # stop; >= 0), -1 = from the planner config
    convergence_tol: -1.0            # converged: best cost improved <= this fraction in the
                                     # window (>= 0), -1 = from the planner config
    rrt_guesses: 2                   # RRTConnect initial guesses beside the straight line
    # A scene task's cost settings (tasks.NAME.cost, docs/planner_interface.md): its
    # control_weight and map_weight are these two (changeable at run time, -1 = the planner
    # config's); its sdf_units and layers.occ_sdf / layers.occ are costmap_publisher's
    # sdf_units and layers (this node plans in the map it receives).
    map_weight: -1.0                 # weight of eq. (8) in STOMP's state cost (>= 0)
    control_weight: -1.0             # STOMP control cost weight (> 0)
    planning_timeout: 30.0           # s; a request planning longer fails
    joint_state_max_age: 1.0         # s; older joint states are not a current state (0 = off)
    joint_state_timeout: 5.0         # s a goal that arrives before the first joint state waits
                                     # for it before failing no_joint_state (0 = fail at once)
    log_throttle: 5.0                # s between repeated rejection warnings
    # -- live human layer and execution monitoring (human/skeleton; README "Live separation
    # monitoring"): protective distance d_p = separation_distance + v_h * T, with
    # T = prediction_horizon + lead_time + max_velocity / (0.9 max_acceleration) + 0.2
    monitor: true                    # with execute: replan / stop while executing; the goal
                                     # succeeds when the arm is there (false: when sent)
    live_constraint: true            # plans keep d_p from the live bodies (false: the
                                     # historical map alone, the paper's methods)
    separation_distance: 0.15        # m, least robot/body surface gap (C)
    prediction_horizon: 0.1          # s, tracking / decision delay (the arm's reaction
                                     # lead_time and stopping time are added to it)
    staleness_timeout: 0.5           # s, an unseen body is dropped; no frame at all (not
                                     # even an empty one) this long: the tracker is silent
    max_skeleton_age: 1.0            # s, a human/skeleton frame stamped earlier than this
                                     # before the node clock is refused (too_old; 0: zero_stamp)
    max_future_stamp: 0.1            # s, clock skew allowed: a later stamp is future_stamp
    max_human_speed: 2.0             # m/s, cap of the measured body speed
    speed_window: 0.2                # s the speed is measured over (0: last two frames,
                                     # tracking jitter then reads as speed)
    lead_time: 0.1                   # s, a stop joins the running motion this far ahead
    replan_budget: 0.5               # s to replan from where the stop ends, else hold
    resume_margin: 0.05              # m beyond d_p before a held arm resumes
    retreat: false                   # true: a stop inside d_p (outside C) may replan /
                                     # resume moving away (beyond ISO/TS 15066's
                                     # protective stop; README "Live separation monitoring")
    goal_tolerance: 0.01             # rad, the goal counts as reached
    execution_timeout: 10.0          # s after the planned end: failed execution_timeout
    # -- speed and separation monitoring (ISO/TS 15066; README "Speed and separation
    # monitoring"): the arm slows along its path to keep
    # S_p = v_h (T_r + T_s) + S_r + S_s + C + Z, T_r = prediction_horizon + lead_time + the
    # measured skeleton age; it stops only when no speed keeps S_p
    ssm: true                        # false: the stop-only monitor (stop whenever the
                                     # remaining motion comes within d_p)
    position_uncertainty: 0.0        # m, Z_d + Z_r
    ssm_buffer: 0.05                 # m the speed caps keep beyond S_p
    ssm_human_speed: directed        # v_h: directed (towards the arm) | measured | standard
    ssm_approach_floor: 0.1          # m/s, the least directed approach speed
    ssm_approach_acceleration: 0.75  # m/s^2 a still hand's approach may speed up by
    ssm_plan_selection: arrival   # replans beside a body: arrival (the soonest) | cost
    ssm_headroom: 0.8                # share of max_acceleration monitored plans are timed
                                     # with (the rest slows the arm along its path)
    goal_wait: 3.0                   # s a goal where a person stands (or whose every path
                                     # a person closes) waits before it fails
                                     # goal_in_live_body / no_path (0: at once)
    tracking_wait: 2.0               # s a new monitored goal waits for skeleton frames while
                                     # the tracker is silent, then fails tracking_lost
    diagnostics_period: 1.0          # s, the node status on /diagnostics
