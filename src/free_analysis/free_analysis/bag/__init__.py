"""Bag I/O of the bench (rosbag2 MCAP and sqlite3): read, write, synthesise, recover, export."""
