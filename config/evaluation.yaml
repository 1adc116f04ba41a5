# `hacoll evaluate` (hacoll_ros.evaluation.experiment; shared/paper Sec. III, issue 5).
# Command-line options override tasks, trials, holdout and seed. Metres, seconds.
evaluation:
  tasks: [short, long]       # bags/<task>/trial_NN: the two threading tasks
  trials: 15                 # planner runs per method, seeds (seed, task, k) (the paper: 15)
  holdout: 5                 # the last 5 trials of each task are kept out of the map and replayed
  seed: 20190520
  robot_task: a_to_b         # start and goal joints from config/scene.yaml: Table I, orderings
  # Further robot tasks planned and replayed on the same maps, reported in their own section:
  # a_to_c's straight line stays out of the human region (where avoidance costs nothing).
  extra_robot_tasks: [a_to_c]
  # Eq. (3) unit ablation: occ_sdf planned again with the sdf in voxels (layer option
  # `units: voxels`, docs/cost_layers.md); the planner's default stays metres.
  units_ablation: true
  # Human-aware timing from the map (planner map_timing, hacoll_ros.core.planning.map_timing): also time
  # every plan's waypoints with the map's ISO/TS 15066 speed bound and report the durations
  # with and without (results.md section); the plans and other metrics are unchanged. To plan
  # and replay with it instead, set planner: {map_timing: {enabled: true}} below.
  map_timing_comparison: false
  methods: [rrt, occ, occ_sdf]
  profile: azure_kinect      # joint profile of the bags
  map_mode: points           # eq. (1): every body-model sample point counts
  occupied_min_count: 1      # H >= this is the human region of the sdf (eq. 3)
  metric_waypoints: 30       # trajcost / trajlen / penetration instants, evenly spaced in time
  # Robot-volume intrusion: the largest depth (m) by which a robot sample sphere (with its
  # radius) enters the voxels with H >= intrusion_min_count (1: every voxel with H > 0; the
  # voxels are cubes, so the region's boundary lies half a voxel from its outermost centres),
  # over the executed motion sampled every intrusion_time_step s or finer (no sample point
  # moving more than half a voxel between samples); plus the share of intruding time samples.
  intrusion_min_count: 1
  intrusion_time_step: 0.01
  # Simulated task success: each held-out trial is replayed against each executed trajectory,
  # the robot starting its motion at these offsets into the human trial (fractions of the
  # trial's duration; the same offsets for every method and planner run) ...
  start_fractions: [0.2, 0.35, 0.5]
  # ... plus this many offsets drawn per held-out trial, uniformly in random_start_range,
  # from numpy default_rng([seed, task index, 1000 + trial number]).
  random_starts: 2
  random_start_range: [0.1, 0.6]
  replay:
    clearance: 0.05          # robot spheres and human capsules closer than this: the robot
                             # blocks the human, the attempt fails
    time_step: 0.02          # sampling of the robot motion during the check
    chunk: 64                # time samples per vectorized block
  # The success rate is a geometric proxy (open-loop humans, a clearance threshold): it is
  # also reported at these clearances (m), from the same replay's per-attempt minimum
  # distances (results.md table, fig_clearance_sweep.png); replay.clearance is always added.
  clearance_sweep: [0.0, 0.02, 0.05, 0.10]
  # Planner options, identical for all three methods (never tuned per method). Empty: use
  # planner_config, or config/planner.yaml when it exists, or the planner's defaults.
  planner: {}
  planner_config: null
  scene: null                # null = config/scene.yaml
  bags_root: null            # null = the bundled bags/
  body_model: null           # null = config/body_model.yaml
  # Closed loop (issues 11 §4 and 15, hacoll_ros.evaluation.closed_loop): the held-out trials
  # of each of `tasks` at several robot start offsets, and the reach scenario bags/reach,
  # replayed as skeleton frames at their recorded times while the arm executes each method's
  # plan for that task (planned once on the task's map) in the mock controller's core (in
  # process, simulated time), in every monitoring mode. --closed-loop / --no-closed-loop
  # override `enabled`; --closed-loop-only runs this part alone and replaces its section of an
  # existing results.md / results.json (closed_loop_*.csv, fig_closed_loop_*.png).
  # Runs: modes x methods x tasks x (heldout_trials x start_fractions + reach_trials); the
  # full campaign below is 4 x 3 x 2 x (5 x 3 + 2) = 408 runs (about 2/3 of them monitored,
  # several seconds each: tens of minutes on 2 shared cores; results/ states what ran).
  closed_loop:
    enabled: true
    tasks: [short, long]     # maps, held-out trials and plans of the runs (among `tasks`)
    # none: no monitoring (open loop); stop: the stop-only monitor; ssm: speed and separation
    # monitoring (slowed along the path, halted only when no speed keeps S_p; the path timed
    # with ssm_headroom of the acceleration limit); ssm_map: ssm with the path and its replans
    # timed by the map-aware timing (planner map_timing on for every method). Every mode runs
    # the same path. (The old `ssm` / `map_timing` switches are the modes ssm / ssm_map.)
    modes: [none, stop, ssm, ssm_map]
    heldout_trials: 5        # the last N held-out trials of each task ...
    start_fractions: [0.2, 0.35, 0.5]  # ... with the robot starting at these fractions of each
    reach_trials: 2          # bags/reach trials per task: the arm meets the hand at the target
    publish_rate: 125.0      # Hz, the mock controller's joint states
    replan_time: 0.06        # s of simulated time per replan / resume, or 'measured'
    max_velocity: null       # rad/s of the closed loop's plans; null = the planner's (pi)
    execution_timeout: 10.0  # s after the planned end: the goal failed
    seed: 0
    # the node's live layer and monitor (stomp_planner parameters of the same names)
    separation_distance: 0.15
    prediction_horizon: 0.1   # s beyond lead_time and the longest brake (they are added)
    staleness_timeout: 0.5
    max_human_speed: 2.0
    speed_window: 0.2         # s a body's speed is measured over (0: the last two frames)
    lead_time: 0.1            # s, a stop joins the running motion this far ahead
    replan_budget: 0.5
    resume_margin: 0.05
    check_step: 0.04
    goal_tolerance: 0.01
    retreat: false            # true: a stop inside d_p (outside C) may replan / resume
                              # moving away (beyond ISO/TS 15066's protective stop)
    ssm_reaction_time: 0.2    # s, T_r of S_p (modes ssm, ssm_map)
    ssm_headroom: 0.8         # share of the acceleration limit the ssm modes' paths are timed at
    ssm_human_speed: directed # v_h of S_p: directed (towards the arm) | measured | standard
    ssm_approach_floor: 0.1   # m/s, the least directed approach speed
    ssm_approach_acceleration: 0.75 # m/s^2 a still hand's approach may speed up by
    ssm_plan_selection: arrival # replans beside a body: arrival (the soonest) | cost
