"""The one table of recording channels: every topic is ``/<robot>/<channel>`` (docs/RECORDING.md).

Drivers, recorder, replay, simulator, player and pipelines spell a channel only through these names.
"""

from __future__ import annotations

VELODYNE_PACKETS = "velodyne/packets"  # VLP-32C data packets, UDP 2368
VELODYNE_POSITION = "velodyne/position"  # Velodyne position packets, UDP 8308
OCULUS_RAW = "oculus/raw"  # Oculus TCP messages
DVL_RAW = "dvl/raw"  # Nortek DVL records and sentences
IMU_RAW = "imu/raw"  # VN-100 binary packets and sentences
MAVLINK_RAW = "mavlink/raw"  # autopilot MAVLink frames (Bar02 depth)
MODEM_TX = "modem/tx"  # keyframe-message frames handed to the modem
MODEM_RX = "modem/rx"  # frames the modem received
GROUND_TRUTH = "ground_truth"  # geometry_msgs/PoseStamped in the shared world frame (simulated missions)

# The sensor names of extrinsics and the simulator -> the channel that carries the sensor's raw units.
SENSOR_CHANNEL: dict[str, str] = {
    "velodyne": VELODYNE_PACKETS,
    "oculus": OCULUS_RAW,
    "dvl": DVL_RAW,
    "imu": IMU_RAW,
    "depth": MAVLINK_RAW,
}


def robot_topic(robot: str, channel: str) -> str:
    """``/<robot>/<channel>``."""
    return f"/{robot}/{channel}"


def split_topic(topic: str) -> tuple[str, str]:
    """``/<robot>/<channel>`` -> (robot, channel), the inverse of ``robot_topic``."""
    robot, _, channel = topic[1:].partition("/")
    return robot, channel
