# costmap_publisher: human/occupancy + scene obstacles (and keep-out boxes, and with the
# live_human layer the live bodies of human/skeleton) -> the combined
# cost map on human/costmap_grid (compact hacoll_grid=1 PointCloud2, 4 B/voxel, the planner's
# input), optionally the old dense cloud on human/costmap, and human/costmap_cloud (voxels
# above cloud_threshold, for RViz/Foxglove). Cost layers: docs/cost_layers.md.
# Keyed /**/costmap_publisher: applies in any namespace (-r __ns:=/cell_a); a plain key would not.
/**/costmap_publisher:
  ros__parameters:
    autostart: true                  # lifecycle node: configure + activate at start (bringup starts it
                                     # with autostart:=false and drives ~/change_state)
    scene_file: ''                   # '' = bundled config/scene.yaml (grid, obstacles, keepout)
    mode: occ_sdf                    # occ (eq. 6) | occ_sdf (eq. 7): the preset used when
                                     # layers is empty; changeable at run time
    # layers: [penetration, obstacles, keepout]  # cost layers in order, name[:rule[:weight]],
                                     # rule add | max | overwrite; layers: occupancy, distance,
                                     # penetration, obstacles, keepout (the scene's keepout
                                     # boxes), live_human (the bodies of human/skeleton now,
                                     # see below); unset = the preset `mode` ([penetration,
                                     # obstacles] = occ_sdf, [occupancy, obstacles] = occ)
    empty_value: 0.9                 # occH where no human was seen (eq. 2)
    occupied_min_count: 1            # H from which a voxel counts as human-occupied
    sdf_units: '0.05'                # m per unit of the sdf inside eq. (3)'s atan | 'm' |
                                     # 'voxels' (a scene task's cost.sdf_units; 0.05: sdfH
                                     # falls off within ~0.2 m of H > 0; 'm' swung the arm
                                     # wide, results/cost_sweep.md); changeable at run time
    cloud_threshold: 0.5
    dense_costmap: false             # true: also the old dense x y z cost cloud (16 B/voxel)
                                     # on human/costmap
    # Topics are relative names (namespace with -r __ns:=/cell_a); rename one by remapping,
    # e.g. --ros-args -r human/costmap_grid:=/elsewhere (the old *_topic parameters are
    # deprecated).
    # The live_human layer (only with live_human in layers, e.g. [penetration, obstacles,
    # live_human]; then human/skeleton is subscribed): the layer's cost within link radius
    # + d_p of each live link axis, d_p = separation_distance + v_h * prediction_horizon.
    # Names, defaults and checks as stomp_planner's; this node has no robot, so its horizon
    # has no lead_time / stopping time (set their sum here to draw the planner's d_p).
    live_rate: 5.0                   # Hz, at most this many rebuilds/s for live-body changes
                                     # (only live_human + the combination are recomputed)
    separation_distance: 0.15        # m, C (>= 0)
    prediction_horizon: 0.1          # s (>= 0)
    staleness_timeout: 0.5           # s, a body unseen this long is dropped, map republished;
                                     # no frame at all this long: silent, the last bodies stay
    max_skeleton_age: 1.0            # s, a human/skeleton frame stamped earlier than this
                                     # before the node clock is refused (too_old; 0: zero_stamp)
    max_future_stamp: 0.1            # s, clock skew allowed: a later stamp is future_stamp
    max_human_speed: 2.0             # m/s, a faster measured speed is clipped
    speed_window: 0.2                # s the speed is measured over (0: last two frames)
    log_throttle: 5.0
    diagnostics_period: 1.0          # s, the node status on /diagnostics
