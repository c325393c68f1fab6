"""Using a trained model on one's own images and videos (``featrecon predict`` / ``odometry``).

* :mod:`.frames` -- the inputs: image files, folders of images, video files, read frame by frame;
* :mod:`.camera` -- which intrinsics are used, and the depth scale when they differ from the
  training camera's;
* :mod:`.depth_files` -- depth as ``.npy``, 16-bit PNG (KITTI's metres x 256) and a colourised PNG
  with a colour bar in metres;
* :mod:`.pointcloud` -- coloured ``.ply`` point clouds;
* :mod:`.predict` -- depth for every frame; :mod:`.odometry` -- the VO net's trajectory of a video.
"""
