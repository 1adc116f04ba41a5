"""Test-wide setup: a private ROS_DOMAIN_ID per test run, localhost-only discovery."""

import os
import random

# Chosen once per pytest process, before any rclpy import, so that concurrent runs on one
# machine (two developers, CI) never see each other's topics.
if 'HACOLL_TEST_DOMAIN_ID' not in os.environ:
    os.environ['HACOLL_TEST_DOMAIN_ID'] = str(random.SystemRandom().randint(1, 100))
os.environ['ROS_DOMAIN_ID'] = os.environ['HACOLL_TEST_DOMAIN_ID']
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
