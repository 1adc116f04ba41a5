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
respawn: false               # restart a node that exits with an error, with backoff:
respawn_delay: 1.0           #   s before the first restart
respawn_factor: 2.0          #   the delay grows by this factor per restart in the window
respawn_max_delay: 30.0      #   s, cap of the delay
max_restarts: 5              #   restarts within respawn_window; one more failure: left down
respawn_window: 300.0        #   s, sliding window over which restarts are counted
grace_s: 10.0                # s the nodes get to exit on SIGINT/SIGTERM before being killed
status_file: ''              # JSON with every node's state, rewritten on change ('' = none)
manage_lifecycle: true       # configure + activate costmap_publisher, stomp_planner and
                             # session_recorder through change_state (they start with
                             # autostart:=false); false: they autostart themselves
lifecycle_timeout: 60.0      # s a managed process gets to answer get_state and for each transition
lifecycle_retry: 1.0         # s: a get_state / change_state not answered is sent again (a killed
                             # node stays in the ROS graph a while; a request to it is lost)
ready_timeout: 60.0          # s a started node gets to appear in the ROS graph; one that does
                             # not (hung while it starts, e.g. in its DDS transport) is killed
                             # and, with respawn, restarted (0 = no check)
mock_controller: false       # true: also start mock_ur_controller (the UR cell without a
                             # robot: executes the planner's trajectories, publishes
                             # joint_states). Keep false on a real cell (ur_robot_driver)
