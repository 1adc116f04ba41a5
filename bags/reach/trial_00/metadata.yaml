rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 11293031205
  starting_time:
    nanoseconds_since_epoch: 1767232800026041785
  message_count: 338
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
    message_count: 338
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - trial_00_0.mcap
  files:
  - path: trial_00_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1767232800026041785
    duration:
      nanoseconds: 11293031205
    message_count: 338
  custom_data:
    hacoll.generator: hacoll_ros.sim.human_demos
    hacoll.task: reach
    hacoll.trial: '0'
    hacoll.seed: 20190520,615,0
    hacoll.camera_frame: depth_camera_link
    hacoll.base_task: short
    hacoll.reach.hand: right
    hacoll.reach.start_s: '5.477'
    hacoll.reach.arrive_s: '6.086'
    hacoll.reach.leave_s: '7.519'
    hacoll.reach.end_s: '8.214'
  ros_distro: jazzy
