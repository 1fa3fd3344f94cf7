"""ROS messages and bags in and out, with no ROS installed (through rosbags).

Modules, one concern each:

- :mod:`mks.ros.typestore`: the one shared rosbags type store and header/time helpers;
- :mod:`mks.ros.pointcloud2`: ``sensor_msgs/PointCloud2`` to and from :class:`~mks.frame.Frame`;
- :mod:`mks.ros.laserscan`: ``sensor_msgs/LaserScan`` to a frame;
- :mod:`mks.ros.image`: depth and colour ``sensor_msgs/Image`` (with ``CameraInfo``) to an organized frame;
- :mod:`mks.ros.tf`: a TF buffer with chain composition and interpolation in time;
- :mod:`mks.ros.spindle`: laser scans on a spinning joint assembled into 3-D clouds;
- :mod:`mks.ros.bag`: open ROS 1 and ROS 2 bags, summarize them and iterate their messages as frames;
- :mod:`mks.ros.record`: write results as a ROS 2 mcap bag.

Importing this package is cheap; rosbags is imported by the modules that need it.
"""
