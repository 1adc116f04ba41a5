"""
Executing a plan beside a person: the controller's model, monitoring, SSM and preemption.

Owns ``jtc_execution`` (the JointTrajectoryController's execution), ``monitor`` (progress,
separation, stop / splice / continue-moving trajectories), ``ssm`` (ISO/TS 15066 speed and
separation monitoring), ``execution_supervisor`` (the one decision flow of an execution),
``preemption`` (a goal that arrives while the arm moves), ``goal_manager`` (goal ids, queue,
final statuses) and ``goal_run`` (``stomp_planner``'s run of one goal, ROS as callables).
Imports every other core subpackage.
"""
