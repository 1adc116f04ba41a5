# Human body model of the occupancy map (hacoll_ros.core.human.body_model; shared/paper Sec. II-A):
# 24 cylindrical links between canonical (Azure Kinect K4ABT) joints. Metres.
body_model:
  points_per_metre: 40.0     # sample density along each link axis and around each ring
  radial_layers: 1           # rings per axial station: 1 = surface ring (plus the axis point)
  min_ring_points: 6         # fewest points on a ring
  radii:                     # cylinder radius per link
    abdomen: 0.12               # pelvis -> spine_navel
    chest: 0.13                 # spine_navel -> spine_chest
    neck: 0.05                  # spine_chest -> neck
    head: 0.1                   # neck -> head
    clavicle_left: 0.05         # spine_chest -> clavicle_left
    shoulder_left: 0.05         # clavicle_left -> shoulder_left
    upper_arm_left: 0.045       # shoulder_left -> elbow_left
    forearm_left: 0.04          # elbow_left -> wrist_left
    hand_left: 0.04             # wrist_left -> hand_left
    fingers_left: 0.03          # hand_left -> handtip_left
    clavicle_right: 0.05        # spine_chest -> clavicle_right
    shoulder_right: 0.05        # clavicle_right -> shoulder_right
    upper_arm_right: 0.045      # shoulder_right -> elbow_right
    forearm_right: 0.04         # elbow_right -> wrist_right
    hand_right: 0.04            # wrist_right -> hand_right
    fingers_right: 0.03         # hand_right -> handtip_right
    hip_left: 0.08              # pelvis -> hip_left
    thigh_left: 0.07            # hip_left -> knee_left
    shank_left: 0.05            # knee_left -> ankle_left
    foot_left: 0.04             # ankle_left -> foot_left
    hip_right: 0.08             # pelvis -> hip_right
    thigh_right: 0.07           # hip_right -> knee_right
    shank_right: 0.05           # knee_right -> ankle_right
    foot_right: 0.04            # ankle_right -> foot_right
  lengths:                   # nominal link length: sets the number of axial samples
    abdomen: 0.2
    chest: 0.2
    neck: 0.15
    head: 0.15
    clavicle_left: 0.05
    shoulder_left: 0.15
    upper_arm_left: 0.3
    forearm_left: 0.25
    hand_left: 0.08
    fingers_left: 0.08
    clavicle_right: 0.05
    shoulder_right: 0.15
    upper_arm_right: 0.3
    forearm_right: 0.25
    hand_right: 0.08
    fingers_right: 0.08
    hip_left: 0.1
    thigh_left: 0.42
    shank_left: 0.42
    foot_left: 0.15
    hip_right: 0.1
    thigh_right: 0.42
    shank_right: 0.42
    foot_right: 0.15
