rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 11473764135
  starting_time:
    nanoseconds_since_epoch: 1767225720018842836
  message_count: 340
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
    message_count: 340
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - trial_02_0.mcap
  files:
  - path: trial_02_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1767225720018842836
    duration:
      nanoseconds: 11473764135
    message_count: 340
  custom_data:
    hacoll.generator: hacoll_ros.sim.human_demos
    hacoll.task: short
    hacoll.trial: '2'
    hacoll.seed: 20190520,0,2
    hacoll.camera_frame: depth_camera_link
  ros_distro: jazzy
