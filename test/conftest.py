"""Test-wide setup: a private ROS_DOMAIN_ID per test run, localhost-only discovery."""

import os

from hacoll_ros.ros.domain import claim_domain_id

# Chosen once per pytest process, before any rclpy import, so that concurrent runs on one
# machine (two developers, CI, a demo) never see each other's topics: the id is locked for the
# run's lifetime (hacoll_ros/ros/domain.py, shared with `hacoll demo`). HACOLL_TEST_DOMAIN_ID
# (set by the caller) overrides the choice.
if 'HACOLL_TEST_DOMAIN_ID' not in os.environ:
    os.environ['HACOLL_TEST_DOMAIN_ID'] = str(claim_domain_id())
os.environ['ROS_DOMAIN_ID'] = os.environ['HACOLL_TEST_DOMAIN_ID']
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
