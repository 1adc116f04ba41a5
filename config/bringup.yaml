# `bringup` (hacoll_ros.nodes.bringup): which nodes to start and with which parameters.
# Each node gets config/<node>.yaml (from this package's config directory), then every file of
# `params_files` in order (later files override earlier ones), then `scene_file` if set.
nodes:
  - skeleton_ingest
  - occupancy_mapper
  - costmap_publisher
  - stomp_planner
params_files: []
scene_file: ''               # '' = the bundled config/scene.yaml
respawn: false               # restart a node that exits with an error
