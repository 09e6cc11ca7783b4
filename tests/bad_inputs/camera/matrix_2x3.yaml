image_width: 64
image_height: 64
camera_matrix:
  rows: 2
  cols: 3
  data: [500.0, 0.0, 32.0, 0.0, 500.0, 32.0]
