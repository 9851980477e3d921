"""On-disk data set readers, one module per format, found through the ``dtsbench.datasets`` entry points.

``base`` (the reader interface, ``open_dataset``), ``io`` (scan, label and text files and their checks),
``calib`` and ``oxts`` (KITTI calibration and GPS/IMU files), one reader each: ``kitti_tracking``,
``semantic_kitti``, ``squeezeseg``, ``folder``, ``rosbag`` (its messages in ``rosbag_messages``).
"""
