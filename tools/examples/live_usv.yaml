# Live sensors of the USV (waterline usv run --config tools/examples/live_usv.yaml --out usv_out).
live:
  robots:
    usv:
      velodyne: {host: 0.0.0.0, port: 2368}
      imu: {port: /dev/ttyUSB0, baudrate: 115200}
      modem: {transport: serial, device: /dev/ttyUSB1, baudrate: 19200}
      extrinsics:
        velodyne: "0.0 0.0 1.8 0.0 0.0 0.0"
