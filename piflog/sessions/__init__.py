"""Sessions: recording real trials into piflog recordings.

``real``: the session loop at the robot (a camera or video source, marker detection, the
operator's verdict per trial); ``rosbag``: a ROS 1 or ROS 2 bag imported as a recording. Their
CSV files (plans, segments, trial windows) are read by :mod:`piflog.csvfiles`. They build on
:mod:`piflog.vision` (sources, detection) and :mod:`piflog.recording` (the writer).
"""
