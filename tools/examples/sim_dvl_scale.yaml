# Field missions whose AUVs' DVLs read 3-5 % off (a sound speed set wrong by 45-75 m/s, or a scale calibration
# missed): dead reckoning that drifts metres. Everything else is the field default.
#   waterline sim harbor --seed 1 --duration 600 --auvs 2 --config tools/examples/sim_dvl_scale.yaml --out M.mcap
sim:
  field_nav:
    dvl_scale_error: [0.03, 0.05]
