"""Bundled generic Velodyne calibrations (ROS-velodyne yaml), one per supported product."""
