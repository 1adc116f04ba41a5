"""
Reading and writing rosbag2 bags: bag directories, bare MCAP files and sqlite3 ``.db3`` files.

This module is the stable import path; the code lives in three modules:

- :mod:`hacoll_ros.io.bag_reader`: :func:`read_messages`, :func:`read_raw_messages`,
  :func:`bag_info`, :func:`open_bag` (tolerant of truncated and corrupt files; its docstring
  says which parts are the ``mcap`` / ``rosbags`` readers' and why the rest is not);
- :mod:`hacoll_ros.io.bag_writer`: :class:`BagWriter`, :class:`BagWriterOptions`;
- :mod:`hacoll_ros.io.bag_types`: the records (:class:`BagMessage`, :class:`RawBagMessage`,
  :class:`BagReadReport`, :class:`TopicInfo`, :class:`BagInfo`), QoS profiles, message
  definitions and the rosbag2 ``metadata.yaml``.
"""

from hacoll_ros.io.bag_reader import (Bag, bag_info, open_bag, read_messages,  # noqa: F401
                                      read_raw_messages)
from hacoll_ros.io.bag_types import (BagInfo, BagMessage, BagReadReport,  # noqa: F401
                                     DEFAULT_QOS, MCAP_MAGIC, message_definition,
                                     parse_qos_profiles, qos_profile_dict, RawBagMessage,
                                     RECORDING_MARKER, ROS_DISTRO, ros_message_class,
                                     rosbag2_metadata, ROSBAG2_VERSION, SQLITE_MAGIC, TopicInfo,
                                     write_metadata_yaml)
from hacoll_ros.io.bag_writer import BagWriter, BagWriterOptions  # noqa: F401

__all__ = ['BagMessage', 'RawBagMessage', 'BagReadReport', 'TopicInfo', 'BagInfo', 'Bag',
           'BagWriter', 'BagWriterOptions', 'open_bag', 'bag_info', 'read_messages',
           'read_raw_messages', 'message_definition', 'qos_profile_dict', 'parse_qos_profiles',
           'ros_message_class', 'DEFAULT_QOS', 'RECORDING_MARKER', 'rosbag2_metadata',
           'write_metadata_yaml']
