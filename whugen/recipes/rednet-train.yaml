# The data the bundled RED-Net checkpoint was trained on: the built-in 0.8 x 0.8 km town with a seed no test
# uses, five strips of 5376 x 1536 images (the paper's 550 m, 0.1 m GSD and 90 % forward overlap, so the
# in-strip baseline is the paper's 53.76 m; short across-track frames and 10 % side overlap spread the
# strips over the whole town), three-view units, every region in the training split.
seed: 2027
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
split: {train: [1, 2, 3, 4, 5, 6]}
check: true
