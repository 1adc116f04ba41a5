# Planner options (hacoll_ros.core.planning.planner.PlannerOptions.from_dict): used by `hacoll plan` and,
# through the `planner_config` parameter, by the stomp_planner node. Units: rad, m, s.
planner:
  method: occ_sdf            # rrt (OMPL RRTConnect baseline) | occ (eq. 6) | occ_sdf (eq. 7)
  num_waypoints: 30          # W of STOMP and of the resampled RRT path (the paper: 30)
  straight_line_guess: true  # initial guesses: the straight joint line ...
  rrt_guesses: 2             # ... and this many RRTConnect paths (skipped when the straight
                             # line is collision-free: they would simplify to it)
  guesses:                   # ... and smooth detours of the line where STOMP's objective is
                             # low (hacoll_ros.core.planning.initial_guesses.GuessOptions)
    count: 2                 # detours kept (0 = none)
    candidates: 24           # candidate via offsets scored per round (one batched cost call)
    rounds: 2                # the second samples around the best with half the spread
    spread: 1.0              # rad, stddev of a moved joint's offset at the midpoint
    joint_probability: 0.5   # chance that a joint moves in a candidate
    min_separation: 0.3      # rad, kept detours differ this much from the line and each other
    routes: [over, left, right]  # directed detours (issue 16 §5): the end effector over, left
                             # and right of the line's costliest waypoint (Jacobian of the
                             # model, any arm; [] = none): on a UR the sampled detours all
                             # lifted the arm and the RRT guesses collapse to the free line
    route_distances: [0.15, 0.3, 0.45]  # m tried per route, the cheapest by STOMP's objective
  map_weight: 1.0            # weight of eq. (8) in the STOMP state cost
  state_cost_samples: volume # where eq. (8) reads the map per link sphere: volume (the largest
                             # cost over the sphere, the map grey-dilated by each radius, so
                             # the links' surface keeps out of the human region) | centres (the
                             # sphere centres on the link axes only)
  state_cost_margin: 0.0125  # m added to each sphere radius with volume (half a 2.5 cm voxel:
                             # also covers the spheres' sweep between waypoints)
  obstacle_weight: 50.0      # static-obstacle clearance penalty (per point, per margin^2)
  clearance_margin: 0.02     # m beyond each sample sphere that the penalty asks for
  joint_limit_weight: 1000.0
  joint_limit_margin: 0.05   # rad
  velocity_weight: 100.0     # penalty on joint steps above max_joint_step between waypoints
  max_joint_step: 0.35       # rad
  collision_margin: 0.0      # m, hard collision check (RRT and final trajectory)
  check_resolution: 0.05     # rad, joint-space step of the hard check along the trajectory
  ik_attempts: 3
  hold_tolerance: 0.001      # rad: a goal this near the start (every joint) is a hold, not planned
  stomp:                     # Kalakrishnan et al. 2011 (hacoll_ros.core.planning.stomp.StompOptions)
    num_rollouts: 8          # K new rollouts per iteration
    reused_rollouts: 4
    max_iterations: 18
    min_iterations: 6
    convergence_tol: 0.001
    convergence_patience: 4
    noise_stddev: 0.3        # rad, peak of the R^-1 shaped noise
    noise_decay: 0.93
    min_noise_fraction: 0.15
    sensitivity: 20.0        # h of exp(-h (S - min S) / (max S - min S))
    control_cost_weight: 0.015 # smoothness; 0.05 (earlier) keeps STOMP next to the line
                             # and its trajcost above OMPL BIT*'s (issue 10 §2). With the
                             # sdf of eq. (3) in 0.05 m units (issue 16) 0.015 gives Occ
                             # 1.10x and Occ+SDF 1.33-1.36x the baseline's tool path with
                             # >= 0.09 m clearance; 0.05 lets Occ+SDF graze H > 0 on the long
                             # map (0.044 m; results/cost_sweep.md). A scene task's
                             # cost.control_weight overrides it.
    step_size: 4.0
    abandon_iteration: 3     # early abandoning: after 3 iterations only the best start goes on
    abandon_keep: 1
  rrt:                       # hacoll_ros.core.planning.rrt_baseline.RrtOptions: STOMP's RRT guesses
    time_limit: 1.0
    planner: RRTConnect      # RRTConnect | RRT
    simplifier: shortcut     # shortcut (numpy-seeded) | ompl | ompl_steps | none
    shortcut_attempts: 20
    resolution: 0.05         # rad, motion check step
    margin: 0.0
  baseline:                  # RrtOptions of method rrt (the paper's RRT baseline)
    time_limit: 1.0
    planner: RRTConnect
    range: 0.25              # rad per RRT step (OMPL's automatic ~6 rad is a straight line or
                             # a far detour)
    simplifier: ompl_steps   # OMPL PathSimplifier: partial shortcuts, B-spline smoothing
    simplify_time: 1.0       # s, upper bound (it stops when no step improves)
    resolution: 0.05
    margin: 0.0
  timing:                    # hacoll_ros.core.planning.timing.TimingOptions (UR limits; the planner caps
                             # them per joint at the robot model's limits, Planner.timing)
    max_velocity: 3.14159265 # rad/s, every joint
    max_acceleration: 5.0    # rad/s^2, ur_moveit_config's conservative value
    velocity_scale: 1.0
    acceleration_scale: 1.0
    method: toppra           # toppra (time-optimal, TOPP-RA) | spline_scaling (the earlier method)
    num_points: 45           # toppra: the waypoints plus even subdivisions, gaps <= T / 44
    optimum_slack: 0.04      # toppra: stop refining within 4 % of TOPP-RA's optimum (each
                             # further round is one more TOPP-RA solve)
  map_timing:                # hacoll_ros.core.planning.map_timing.MapTimingOptions: human-aware timing from
                             # the map. Near the region H > 0 the speed is bounded so that the
                             # arm can stop before a person leaving it reaches it (ISO/TS 15066:
                             # S_p = v_h (T_r + T_s) + v_r T_r + S_s + C + Z <= d, the stop as
                             # the monitor's brake: T_s = |qdot| / (0.9 a_max) + 0.2 s)
    enabled: false           # off: the time-optimal timing above, unchanged
    methods: [rrt, occ, occ_sdf]  # the presets (planner methods) that get it when enabled
    human_speed: 1.6         # v_h, m/s (ISO/TS 15066's default)
    reaction_time: 0.2       # T_r, s = the monitor's prediction_horizon 0.1 + lead_time 0.1
    separation_distance: 0.15  # C, m (the live monitor's separation_distance)
    uncertainty: 0.0         # Z_d + Z_r, m
    min_speed_fraction: 0.1  # floor: never below 10 % of the joint velocity limit (where the
                             # region is nearer than v_h (T_r + 0.2 s) + C, about 0.79 m, the
                             # map cannot promise a stop; the live monitor takes over there)
  ik:                        # hacoll_ros.core.robot.robot_model.IkOptions
    max_iterations: 200
    restarts: 12
    solutions: 4             # with a reference (the start): nearest of the first 4 found
    damping: 0.001
    position_tolerance: 0.00001  # m
    orientation_tolerance: 0.0001  # rad
    stall_iterations: 30     # a restart whose error has not fallen 1 % in 30 iterations gives up
                             # (stuck at a joint limit; it ran all 200 iterations, 8.5 ms, before)
    closed_form: true        # a UR arm whose FK matches a UR DH table: every branch in closed form
                             # (0.2 ms; the iterations above only when no branch reaches the pose)
