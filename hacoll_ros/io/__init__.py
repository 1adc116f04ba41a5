"""File formats: rosbag2 bags, MAP.npz and COST.npz."""
