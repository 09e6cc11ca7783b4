image_height: 64
camera_name: cam
camera_matrix:
  rows: 3
  cols: 3
  data: [500.0, 0.0, 32.0, 0.0, 500.0, 32.0, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
