# The paper's settings (Liu & Ji 2020): 11 strips of 5376 x 5376 images, 550 m above ground, 0.1 m GSD,
# 90 % forward and 80 % side overlap, five-view 768 x 384 units with a 0.1 m depth interval, areas
# 1, 4, 5, 6 for training and 2, 3 for testing, over a 6.7 x 2.2 km town with the six kinds of area.
seed: 2020
scene:
  synth: {size_x_m: 6700.0, size_y_m: 2200.0, look: aerial}   # aerial: varied materials and crowns; flat: the old look
  tile_m: 100.0       # renders load only the tiles a camera sees (about 0.8 GB per process)
flight:
  height_agl_m: 550.0
  gsd_m: 0.1
  width_px: 5376
  height_px: 5376
  forward_overlap: 0.9
  side_overlap: 0.8
  strips: 11
# the aerial look's default sun (azimuth clockwise from north, elevation, sky share): cast shadows,
# view-independent, so the ground truth stays exact; `lighting: none` renders unlit
lighting: {sun_azimuth_deg: 135.0, sun_elevation_deg: 45.0, ambient: 0.35, shadows: true}
render: {renderer: raster, antialias: 1, texture_filter: area, depth_interval_m: 0.1}
crop: {views: 5, tile_w: 768, tile_h: 384, pairs: default, depth_range: tile, depth_interval_m: 0.1}
stereo: {tile_w: 768, tile_h: 384}
split: {train: [1, 4, 5, 6], test: [2, 3]}
check: true
jobs: 2
