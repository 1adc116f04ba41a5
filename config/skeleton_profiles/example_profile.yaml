# A skeleton profile defined in YAML (hacoll_ros.core.human.skeleton.get_profile('path/to/this.yaml')).
# `joints`: source joint names in source order (PoseArray order, or marker id % 100).
# `canonical`: source name -> canonical K4ABT joint (hacoll_ros.core.human.skeleton.CANONICAL_JOINTS);
# source joints not listed have no canonical counterpart and are ignored.
profile:
  name: upper_body_tracker
  joints: [head, neck, chest, l_shoulder, l_elbow, l_wrist, l_hand, r_shoulder, r_elbow,
           r_wrist, r_hand, marker_on_table]
  canonical:
    head: head
    neck: neck
    chest: spine_chest
    l_shoulder: shoulder_left
    l_elbow: elbow_left
    l_wrist: wrist_left
    l_hand: hand_left
    r_shoulder: shoulder_right
    r_elbow: elbow_right
    r_wrist: wrist_right
    r_hand: hand_right
