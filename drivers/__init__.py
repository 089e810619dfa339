"""Sensor wire formats, live transports and the MCAP record/replay edge."""
