"""
Executing a plan beside a person: the controller's model, monitoring, SSM and preemption.

Owns ``jtc_execution`` (the JointTrajectoryController's execution), ``monitor`` (progress,
separation, stop / splice / continue-moving trajectories), ``ssm`` (ISO/TS 15066 speed and
separation monitoring), ``execution_supervisor`` (the one decision flow of an execution),
``preemption`` (a goal that arrives while the arm moves) and ``goal_manager`` (goal ids, queue,
final statuses). Imports every other core subpackage.
"""
