# The bundled work cell (shared/paper Fig. 6a): a UR arm on a table, a person across the table
# threading a string, the robot moving an object from A to B. Workspace frame `world`: origin at
# the robot base, z up, table top at z = 0. Metres and radians throughout.
scene:
  frame: world
  grid:                      # the voxel grid of H and of every cost layer
    origin: [-0.6, -0.6, -0.2]
    upper: [1.0, 1.4, 1.0]
    resolution: 0.025        # 64 x 80 x 48 voxels
  robot:
    model: ur5e              # ur5e (Universal Robots' kinematics) | ur3 | ur5 | ur10 | urdf path
    tf_prefix: ''
    base_xyz: [0.0, 0.0, 0.0]
    base_rpy: [0.0, 0.0, 0.0]
  camera:                    # the skeleton sensor (Azure Kinect depth camera) in the workspace
    frame: depth_camera_link # frame_id of its body_tracking_data markers
    xyz: [1.2, -0.3, 0.9]    # camera origin in `world`, metres
    rpy: [-2.2, 0.0, 0.8]    # fixed-axis roll, pitch, yaw of the camera in `world`, radians
    # quat: [x, y, z, w]     # ... or the orientation as a quaternion (not both)
  # Several sensors (or mounts): replace `camera:` by a list keyed by frame_id, e.g.
  # cameras:
  #   - {frame_id: kinect_a, xyz: [1.2, -0.3, 0.9], rpy: [-2.2, 0.0, 0.8]}
  #   - {frame_id: kinect_b, xyz: [-0.6, 1.6, 1.1], quat: [-0.6945, 0.4751, -0.3051, 0.4459]}
  # Markers in a frame no camera declares are rejected (wrong_frame). Any key not shown in
  # this file is an error naming the file and the key.
  obstacles:                 # eq. (5): boxes (centre, full size) and vertical cylinders
    - {type: box, name: table, center: [0.25, 0.25, -0.03], size: [1.3, 1.5, 0.06]}
    - {type: cylinder, name: string_post_short, center: [0.22, 0.40, 0.04], radius: 0.02,
       height: 0.08}
    - {type: cylinder, name: string_post_long, center: [0.30, 0.58, 0.06], radius: 0.02,
       height: 0.12}
  keepout: []                # soft keep-out boxes of the `keepout` cost layer (used only when
                             # a layers list names it, docs/cost_layers.md), e.g.
                             # - {name: tray, center: [0.5, -0.2, 0.1], size: [0.2, 0.2, 0.2]}
  human:                     # where the simulated person stands and works (hacoll_ros.sim)
    stand_xy: [0.25, 1.15]   # pelvis position on the floor plane, across the table
    facing_yaw: -1.5708      # facing -y, towards the robot
    floor_z: -0.75
    height: 1.75
    tasks:
      short:                 # 5 cm string, worked close to the robot base
        work_center: [0.22, 0.40, 0.10]
        work_radius: 0.07
        trial_duration: [8.0, 12.0]
      long:                  # 20 cm string: a larger region and longer trials
        work_center: [0.30, 0.58, 0.16]
        work_radius: 0.16
        trial_duration: [14.0, 20.0]
  tasks:                     # robot motions A -> B (joint order of the UR driver)
    a_to_b:                  # ur5e at the origin: tool0 15 cm above the table, pointing down;
      # the straight joint line only turns the shoulder pan (-0.65 -> 2.05 rad), so tool0
      # sweeps an arc of radius ~0.45 m at z = 0.15 m right over the short-string work centre
      # (5 cm from [0.22, 0.40, 0.10]) and past the long-string region; 2.5 cm clear of the
      # short post, both ends collision-free.
      start: [-0.65, -1.31, 2.28, -2.54, -1.5708, 0.0]
      goal: [2.05, -1.31, 2.28, -2.54, -1.5708, 0.0]
      goal_pose: [-0.317, 0.3209, 0.1499, 0.9714, 0.2373, 0.0001, 0.0004]   # tool0 at goal
      # cost:                # optional per-task cost settings (issue 16; unset = the planner's,
      #   sdf_units: 0.05    # hacoll_ros.core.maps.task_cost, docs/cost_layers.md): eq. (3)'s unit
      #   map_weight: 1.0    # (a length in m | m | voxels), eq. (8)'s weight, STOMP's control
      #   control_weight: 0.015  # cost weight and per STOMP method a layer list; used by
      #   layers: {occ_sdf: [penetration, obstacles, 'keepout:max:1.5']}  # hacoll plan and
      #                      # hacoll evaluate; on the nodes: docs/planner_interface.md
    a_to_c:                  # the same start A, the shoulder pan turning the other way
      # (-0.65 -> -2.6 rad): tool0 sweeps the arc on the robot's side of the table, away from
      # the person, to C = [-0.301, -0.336, 0.15]. Its straight joint line stays out of the
      # human region of both bundled maps (zero penetration, zero volume intrusion; `hacoll
      # evaluate` measures and reports it): the task where avoiding the human costs nothing.
      start: [-0.65, -1.31, 2.28, -2.54, -1.5708, 0.0]
      goal: [-2.6, -1.31, 2.28, -2.54, -1.5708, 0.0]
