image_width: 64
image_height: 64
camera_name: cam
