# Live sensors of one AUV (waterline auv run --config tools/examples/live_auv1.yaml --robot auv1).
# Every other section of the config keeps its defaults (waterline config dump shows them all).
live:
  robots:
    auv1:
      oculus: {host: 192.168.1.10, port: 52100, range_m: 30.0, gain_percent: 50.0, master_mode: 1, ping_rate: 3}
      dvl: {transport: tcp, host: 192.168.2.201, port: 9002}
      imu: {port: /dev/ttyUSB0, baudrate: 115200}
      mavlink: {connection: "udpin:0.0.0.0:14550"}
      modem: {transport: serial, device: /dev/ttyUSB1, baudrate: 19200}
      extrinsics:
        oculus: "0.6 0.0 0.1 0.0 0.1745 0.0"
        dvl: "0.2 0.0 -0.2 3.14159265 0.0 0.0"
        depth: "-0.4 0.0 0.1 0.0 0.0 0.0"
