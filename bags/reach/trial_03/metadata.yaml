rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 9373944381
  starting_time:
    nanoseconds_since_epoch: 1767232980022239662
  message_count: 279
  topics_with_message_count:
  - topic_metadata:
      name: /body_tracking_data
      type: visualization_msgs/msg/MarkerArray
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 0
          nsec: 0
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 0
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf
    message_count: 279
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - trial_03_0.mcap
  files:
  - path: trial_03_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1767232980022239662
    duration:
      nanoseconds: 9373944381
    message_count: 279
  custom_data:
    hacoll.generator: hacoll_ros.sim.human_demos
    hacoll.task: reach
    hacoll.trial: '3'
    hacoll.seed: 20190520,615,3
    hacoll.camera_frame: depth_camera_link
    hacoll.base_task: short
    hacoll.reach.hand: right
    hacoll.reach.start_s: '4.268'
    hacoll.reach.arrive_s: '4.947'
    hacoll.reach.leave_s: '6.002'
    hacoll.reach.end_s: '6.63'
  ros_distro: jazzy
