# What `whugen demo` runs: the built-in 0.8 x 0.8 km town, 3 strips of 5 full-size images, five-view and
# stereo tiles, and a check of everything written. A few minutes on two cores.
seed: 0
scene:
  synth: {size_x_m: 800.0, size_y_m: 800.0, look: aerial}   # aerial: varied materials and crowns; flat: the old look
flight:
  height_agl_m: 550.0
  gsd_m: 0.1
  width_px: 5376
  height_px: 5376
  forward_overlap: 0.9
  side_overlap: 0.8
  strips: 3
  images_per_strip: 5
# the aerial look's default sun (azimuth clockwise from north, elevation, sky share): cast shadows,
# view-independent, so the ground truth stays exact; `lighting: none` renders unlit
lighting: {sun_azimuth_deg: 135.0, sun_elevation_deg: 45.0, ambient: 0.35, shadows: true}
render: {renderer: raster, antialias: 1, texture_filter: area, depth_interval_m: 0.1}
crop: {views: 5, tile_w: 768, tile_h: 384, pairs: default, depth_range: tile, depth_interval_m: 0.1}
stereo: {tile_w: 768, tile_h: 384}
split: {train: [1, 4, 5, 6], test: [2, 3]}
check: true
