"""KITTI on disk: the file formats (:mod:`.files`), the odometry and raw layouts as datasets
(:mod:`.odometry`, :mod:`.raw`) and the Eigen test split (:mod:`.eigen_split`, ``splits/``)."""
