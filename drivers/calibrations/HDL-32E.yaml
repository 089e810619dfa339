# Generic HDL-32E calibration: vertical angles from the HDL-32E User Manual (63-9113), laser elevation table;
# no per-unit rotational or offset corrections. Replace with your unit's calibration when you have it.
distance_resolution: 0.002
lasers:
  - laser_id: 0
    rot_correction: 0.0
    vert_correction: -0.535292482
  - laser_id: 1
    rot_correction: 0.0
    vert_correction: -0.162839219
  - laser_id: 2
    rot_correction: 0.0
    vert_correction: -0.511905070
  - laser_id: 3
    rot_correction: 0.0
    vert_correction: -0.139626340
  - laser_id: 4
    rot_correction: 0.0
    vert_correction: -0.488692191
  - laser_id: 5
    rot_correction: 0.0
    vert_correction: -0.116413461
  - laser_id: 6
    rot_correction: 0.0
    vert_correction: -0.465479312
  - laser_id: 7
    rot_correction: 0.0
    vert_correction: -0.093026049
  - laser_id: 8
    rot_correction: 0.0
    vert_correction: -0.442091900
  - laser_id: 9
    rot_correction: 0.0
    vert_correction: -0.069813170
  - laser_id: 10
    rot_correction: 0.0
    vert_correction: -0.418879020
  - laser_id: 11
    rot_correction: 0.0
    vert_correction: -0.046600291
  - laser_id: 12
    rot_correction: 0.0
    vert_correction: -0.395666141
  - laser_id: 13
    rot_correction: 0.0
    vert_correction: -0.023212879
  - laser_id: 14
    rot_correction: 0.0
    vert_correction: -0.372278729
  - laser_id: 15
    rot_correction: 0.0
    vert_correction: 0.000000000
  - laser_id: 16
    rot_correction: 0.0
    vert_correction: -0.349065850
  - laser_id: 17
    rot_correction: 0.0
    vert_correction: 0.023212879
  - laser_id: 18
    rot_correction: 0.0
    vert_correction: -0.325852971
  - laser_id: 19
    rot_correction: 0.0
    vert_correction: 0.046600291
  - laser_id: 20
    rot_correction: 0.0
    vert_correction: -0.302465559
  - laser_id: 21
    rot_correction: 0.0
    vert_correction: 0.069813170
  - laser_id: 22
    rot_correction: 0.0
    vert_correction: -0.279252680
  - laser_id: 23
    rot_correction: 0.0
    vert_correction: 0.093026049
  - laser_id: 24
    rot_correction: 0.0
    vert_correction: -0.256039801
  - laser_id: 25
    rot_correction: 0.0
    vert_correction: 0.116413461
  - laser_id: 26
    rot_correction: 0.0
    vert_correction: -0.232652389
  - laser_id: 27
    rot_correction: 0.0
    vert_correction: 0.139626340
  - laser_id: 28
    rot_correction: 0.0
    vert_correction: -0.209439510
  - laser_id: 29
    rot_correction: 0.0
    vert_correction: 0.162839219
  - laser_id: 30
    rot_correction: 0.0
    vert_correction: -0.186226631
  - laser_id: 31
    rot_correction: 0.0
    vert_correction: 0.186226631
num_lasers: 32
