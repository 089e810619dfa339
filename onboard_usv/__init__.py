"""The USV half: LiDAR odometry, inter-robot loop closure, PCM and the merged pose graph."""
