# session_recorder: one rosbag2 MCAP bag directory per session (hacoll_ros/nodes/session_recorder.py)
# Keyed /**/session_recorder: applies in any namespace (-r __ns:=/cell_a); a plain key would not.
/**/session_recorder:
  ros__parameters:
    autostart: true                  # lifecycle node: configure + activate at start (bringup starts it
                                     # with autostart:=false and drives ~/change_state)
    output_dir: sessions              # <output_dir>/session_<UTC timestamp>/
    session_prefix: session
    topics:                           # names or shell-style patterns, relative to the namespace
      - body_tracking_data
      - human/*
      - stomp_planner/goal_joints
      - stomp_planner/goal_pose
      - stomp_planner/feedback
      - stomp_planner/status
      - stomp_planner/trajectory
      - scaled_joint_trajectory_controller/joint_trajectory
      - joint_states
    all_topics: false                 # true: record everything except `exclude`
    exclude: [/rosout, /parameter_events, '~/*']   # ~/ = this node's own topics
    discovery_period: 0.5             # s
    compression: zstd                 # zstd | none
    chunk_size: 1048576               # bytes (uncompressed)
    max_chunk_age: 1.0                # s: a SIGKILL loses at most this much (then: hacoll bag-reindex)
    split_size: 0                     # bytes; 0 = one file
    split_duration: 0.0               # s; 0 = one file
    queue_depth: 1000
    reliable_keep_all: true
    drain_timeout: 2.0                # s
    status_period: 1.0                # s
    exit_on_stop: true
    reindex_unfinished: true          # at start, repair sessions a killed recorder left here
    diagnostics_period: 1.0           # s, the node status on /diagnostics
