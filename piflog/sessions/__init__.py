"""Sessions: recording real trials into piflog recordings.

``real``: the session loop at the robot (a camera or video source, marker detection, the
operator's verdict per trial); ``rosbag``: a ROS 1 or ROS 2 bag imported as a recording;
``csvfiles``: the CSV files both read (plans, segments, trial windows). They build on
:mod:`piflog.vision` (sources, detection) and :mod:`piflog.recording` (the writer).
"""
