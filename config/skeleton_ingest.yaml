# skeleton_ingest: tracker skeletons -> /human/skeleton (canonical, workspace frame).
# The camera extrinsic (camera_frame, camera_xyz, camera_rpy, camera_quat) defaults to the
# scene file's `camera:` block; set them here only to override the scene.
skeleton_ingest:
  ros__parameters:
    scene_file: ''                   # '' = bundled config/scene.yaml
    marker_topic: body_tracking_data # Azure Kinect driver MarkerArray; '' = off
    marker_profile: azure_kinect     # azure_kinect | kinect_v2 | openni | profile YAML path
    pose_topic: ''                   # PoseArray input (one body); '' = off
    pose_profile: azure_kinect
    output_topic: /human/skeleton
    queue_depth: 100                 # marker and pose subscription depth (best effort)
    raw_markers: true                # decode MarkerArray CDR directly (13x faster than rclpy)
    required_joints: [neck, head, shoulder_left, elbow_left, hand_left, shoulder_right,
                      elbow_right, hand_right]
    min_bone_length: 0.01            # m
    max_bone_length: 0.8             # m
    max_abs_coordinate: 100.0        # m
    reject_outside_grid: false
    log_throttle: 5.0                # s between rejection warnings
    stats_period: 1.0                # s, ~/stats
