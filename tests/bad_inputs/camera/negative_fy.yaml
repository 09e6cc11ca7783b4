header:
  frame_id: cam
height: 64
width: 64
K: [500.0, 0, 32, 0, -500.0, 32, 0, 0, 1]
