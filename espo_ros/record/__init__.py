"""Run records: MCAP files rosbag2, Foxglove and the mcap tools read. No ROS, no torch."""
