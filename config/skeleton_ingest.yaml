# skeleton_ingest: tracker skeletons -> human/skeleton (canonical, workspace frame).
# The camera extrinsic (camera_frame, camera_xyz, camera_rpy, camera_quat: the first camera;
# extra_cameras: "frame_id x y z qx qy qz qw" per further sensor) defaults to the
# scene file's `camera:` / `cameras:`; set them here only to override the scene.
# Keyed /**/skeleton_ingest: applies in any namespace (-r __ns:=/cell_a); a plain key would not.
/**/skeleton_ingest:
  ros__parameters:
    scene_file: ''                   # '' = bundled config/scene.yaml
    marker_topic: body_tracking_data # Azure Kinect driver MarkerArray; '' = off (kept: a switch)
    marker_profile: azure_kinect     # azure_kinect | kinect_v2 | openni | profile YAML path
    pose_topic: ''                   # PoseArray input (one body); '' = off
    pose_profile: azure_kinect
    # Topics are relative names (namespace with -r __ns:=/cell_a); rename one by remapping,
    # e.g. --ros-args -r human/skeleton:=/elsewhere (the old *_topic parameters are deprecated).
    queue_depth: 100                 # marker and pose subscription depth (best effort)
    raw_markers: true                # decode MarkerArray CDR directly (13x faster than rclpy)
    required_joints: [neck, head, shoulder_left, elbow_left, hand_left, shoulder_right,
                      elbow_right, hand_right]
    min_bone_length: 0.01            # m; a shorter bone drops its distal joint
    max_bone_length: 0.8             # m; a longer bone rejects the body
    max_abs_coordinate: 100.0        # m
    # Noisy joints are dropped one by one (counted in ~/stats joints_dropped), not the body;
    # see config/skeleton_profiles/README.md.
    min_confidence: 0.5              # [0, 1]; profiles with a confidence (Kinect v2 states:
                                     # 0.5 keeps inferred joints, 1.0 drops them)
    max_joint_speed: 5.0             # m/s since the joint's last accepted position; 0 = off
    track_timeout: 1.0               # s (message stamps) until an unseen body id is forgotten
    reject_outside_grid: false
    log_throttle: 5.0                # s between rejection warnings
    stats_period: 1.0                # s, ~/stats
    diagnostics_period: 1.0          # s, the node status on /diagnostics
    diagnostics_stale_after: 5.0     # s without input while a publisher is matched: WARN
