"""
The arm: models, kinematics and inverse kinematics of any serial revolute arm.

Owns ``robot_models`` (UR DH and example-robot-data presets, URDF loading, collision geometry),
``kinematics`` (``RobotModel``: joints, limits, link sample spheres, batched FK), ``ik`` (damped
least squares) and ``robot_model`` (the facade re-exporting them). Imports the core foundation
only (it knows no person and no map).
"""
