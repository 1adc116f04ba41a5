"""
QoS profiles of the suite, in one place.

- Skeleton streams: best effort, keep last 10 (sensor data; a late frame is worthless).
- Maps and the latest trajectory: reliable, transient local, depth 1 (late joiners get the
  current value).
- Commands, feedback and status: reliable, volatile, depth 10.
- Goals and goal status (the planner's ``~/goal_*`` and ``~/status``): reliable, volatile,
  depth 1000, so that a burst of goals, and the two status messages of each, are not
  overwritten in a keep-last queue before they are taken. Clients use it on their side too
  (any depth matches, but a depth-10 reader or writer loses the burst).
- ``/diagnostics``: reliable, volatile, depth 10, as ``diagnostic_updater`` publishes it (the
  aggregator's subscription matches it).
"""

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

SENSOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)

LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)

GOAL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)

DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
