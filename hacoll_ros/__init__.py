"""
hacoll_ros: human-behaviour-aware motion planning for Universal Robots arms.

After Zhao and Pan, "Considering Human Behavior in Motion Planning for Smooth Human-Robot
Collaboration in Close Proximity".
"""

__version__ = '0.1.0'
