# Generic VLP-16 calibration: vertical angles from the VLP-16 User Manual (63-9243), laser elevation table;
# no per-unit rotational or offset corrections. Replace with your unit's calibration when you have it.
distance_resolution: 0.002
lasers:
  - laser_id: 0
    rot_correction: 0.0
    vert_correction: -0.261799388
  - laser_id: 1
    rot_correction: 0.0
    vert_correction: 0.017453293
  - laser_id: 2
    rot_correction: 0.0
    vert_correction: -0.226892803
  - laser_id: 3
    rot_correction: 0.0
    vert_correction: 0.052359878
  - laser_id: 4
    rot_correction: 0.0
    vert_correction: -0.191986218
  - laser_id: 5
    rot_correction: 0.0
    vert_correction: 0.087266463
  - laser_id: 6
    rot_correction: 0.0
    vert_correction: -0.157079633
  - laser_id: 7
    rot_correction: 0.0
    vert_correction: 0.122173048
  - laser_id: 8
    rot_correction: 0.0
    vert_correction: -0.122173048
  - laser_id: 9
    rot_correction: 0.0
    vert_correction: 0.157079633
  - laser_id: 10
    rot_correction: 0.0
    vert_correction: -0.087266463
  - laser_id: 11
    rot_correction: 0.0
    vert_correction: 0.191986218
  - laser_id: 12
    rot_correction: 0.0
    vert_correction: -0.052359878
  - laser_id: 13
    rot_correction: 0.0
    vert_correction: 0.226892803
  - laser_id: 14
    rot_correction: 0.0
    vert_correction: -0.017453293
  - laser_id: 15
    rot_correction: 0.0
    vert_correction: 0.261799388
num_lasers: 16
