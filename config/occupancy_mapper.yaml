# occupancy_mapper: human/skeleton -> H (eq. 1) -> human/occupancy; ~/reset, ~/save.
# Keyed /**/occupancy_mapper: applies in any namespace (-r __ns:=/cell_a); a plain key would not.
/**/occupancy_mapper:
  ros__parameters:
    scene_file: ''                   # '' = bundled config/scene.yaml (grid geometry)
    body_model_file: ''              # '' = bundled config/body_model.yaml
    mode: points                     # points (eq. 1) | voxels_once
    queue_depth: 100                 # input subscription depth (best effort): bursts are kept
    max_batch_frames: 256            # queued frames that trigger an update of H before a tick
    # Topics are relative names (namespace with -r __ns:=/cell_a); rename one by remapping,
    # e.g. --ros-args -r human/occupancy:=/elsewhere (the old *_topic parameters are deprecated).
    publish_rate: 2.0                # Hz, when H changed
    save_path: MAP.npz               # written by ~/save (relative to the working directory)
    initial_map: ''                  # MAP.npz on the scene grid loaded at start (a corrupt or
                                     # mismatching file: exit 1 with the reason); '' = empty
    log_throttle: 5.0
    diagnostics_period: 1.0          # s, the node status on /diagnostics
    diagnostics_stale_after: 5.0     # s without input while a publisher is matched: WARN
