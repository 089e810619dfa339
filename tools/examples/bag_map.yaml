# waterline import --map: which bag topic is which robot's which channel (see README, `waterline import`).
robots:            # robot id -> role (usv | auv)
  usv: usv
  auv1: auv
topics:            # bag topic -> /<robot>/<raw channel> or /<robot>/ground_truth
  /velodyne_packets: /usv/velodyne/packets        # velodyne_msgs/VelodyneScan from the ROS velodyne driver
  /auv1/sonar/raw: /auv1/oculus/raw               # raw Oculus messages as std_msgs/UInt8MultiArray
  /auv1/dvl/raw: /auv1/dvl/raw                    # raw Nortek records
  /auv1/imu/raw: /auv1/imu/raw                    # raw VectorNav packets
  /auv1/mavlink/raw: /auv1/mavlink/raw            # raw MAVLink frames (SCALED_PRESSURE2 from the Bar02)
  /usv/gps/pose: /usv/ground_truth                # geometry_msgs/PoseStamped (e.g. RTK) for evaluation
extrinsics:        # <robot>.<sensor> -> x y z roll pitch yaw (m, rad) in the body frame
  usv.velodyne: "0 0 1.8 0 0 0"
  auv1.oculus: "0.6 0 0.1 0 0.1745 0"
