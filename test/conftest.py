"""Test-wide setup: a private ROS_DOMAIN_ID per pytest process, localhost-only discovery."""

import os

from hacoll_ros.ros.domain import claim_domain_id
from support.domains import choose_domain_id

# Chosen once per pytest process (a run alone, or each pytest-xdist worker), before any rclpy
# import, so that concurrent runs on one machine (two developers, CI, a demo) and the workers of
# one run never see each other's topics: the id is locked for the process's lifetime
# (hacoll_ros/ros/domain.py, shared with `hacoll demo`). HACOLL_TEST_DOMAIN_ID set by the caller
# overrides the choice; under xdist worker gw<N> then takes that id + N (test/support/domains.py).
os.environ['ROS_DOMAIN_ID'] = str(choose_domain_id(os.environ, claim_domain_id, os.getpid()))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
