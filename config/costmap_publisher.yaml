# costmap_publisher: /human/occupancy + scene obstacles -> /human/costmap (dense) and
# /human/costmap_cloud (voxels above cloud_threshold).
costmap_publisher:
  ros__parameters:
    scene_file: ''                   # '' = bundled config/scene.yaml (grid, obstacles)
    mode: occ_sdf                    # occ (eq. 6) | occ_sdf (eq. 7); changeable at run time
    empty_value: 0.9                 # occH where no human was seen (eq. 2)
    occupied_min_count: 1            # H from which a voxel counts as human-occupied
    cloud_threshold: 0.5
    input_topic: /human/occupancy
    costmap_topic: /human/costmap
    cloud_topic: /human/costmap_cloud
    log_throttle: 5.0
    diagnostics_period: 1.0          # s, the node status on /diagnostics
