# Kinect v2 joints with their per-joint tracking state (see README.md in this folder).
# For a bridge that publishes the 25 Kinect v2 joints as a MarkerArray (marker id =
# body_id * 100 + joint index in the Kinect v2 JointType order) and writes each joint's
# TrackingState into the marker's color.a: 0 = NotTracked, 1 = Inferred, 2 = Tracked
# (kinect.h TrackingState_* values). The levels map them to confidences in [0, 1]; the
# skeleton_ingest parameter min_confidence (default 0.5) then keeps inferred joints and drops
# not-tracked ones; min_confidence 1.0 drops inferred joints too.
profile:
  name: kinect_v2_tracking_state
  base: kinect_v2
  confidence:
    source: marker_alpha
    levels: {0: 0.0, 1: 0.5, 2: 1.0}
