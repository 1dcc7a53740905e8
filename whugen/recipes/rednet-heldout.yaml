# The held-out check of the bundled RED-Net checkpoint: the same flight over a town with a seed that neither
# training nor any test uses; the test split (regions 2 and 3, the paper's) is what `whugen validate` and
# `whugen rednet eval` are measured on (docs/rednet.md).
seed: 4711
scene:
  synth: {size_x_m: 800.0, size_y_m: 800.0, look: aerial}
lighting: {sun_azimuth_deg: 135.0, sun_elevation_deg: 45.0, ambient: 0.35, shadows: true}
flight:
  height_agl_m: 550.0
  gsd_m: 0.1
  width_px: 5376
  height_px: 1536
  forward_overlap: 0.9
  side_overlap: 0.1
  strips: 5
render: {renderer: raster, antialias: 1, texture_filter: area, depth_interval_m: 0.1}   # the default pixels
crop: {views: 3, tile_w: 768, tile_h: 384, pairs: default, depth_range: tile, depth_interval_m: 0.1}
stereo: null
split: {train: [1, 4, 5, 6], test: [2, 3]}
check: true
