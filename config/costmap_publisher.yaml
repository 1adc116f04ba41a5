# costmap_publisher: human/occupancy + scene obstacles -> human/costmap (dense) and
# human/costmap_cloud (voxels above cloud_threshold).
# Keyed /**/costmap_publisher: applies in any namespace (-r __ns:=/cell_a); a plain key would not.
/**/costmap_publisher:
  ros__parameters:
    scene_file: ''                   # '' = bundled config/scene.yaml (grid, obstacles)
    mode: occ_sdf                    # occ (eq. 6) | occ_sdf (eq. 7); changeable at run time
    empty_value: 0.9                 # occH where no human was seen (eq. 2)
    occupied_min_count: 1            # H from which a voxel counts as human-occupied
    cloud_threshold: 0.5
    # Topics are relative names (namespace with -r __ns:=/cell_a); rename one by remapping,
    # e.g. --ros-args -r human/costmap:=/elsewhere (the old *_topic parameters are deprecated).
    log_throttle: 5.0
