"""Sessions: recording real trials into piflog recordings.

``real``: the session driver at the robot (a camera or video source, marker detection, the
operator's verdict per trial), with ``plan`` (the plan and the cuts it records), ``pump`` (the
thread reading the frames) and ``accounting`` (what was recorded, counted and checked);
``wrench`` (``sources``, ``stream``, ``record``): a force/torque source, the thread
reading it beside the frames, and what a trial records of it; ``rosbag``: a ROS 1 or ROS 2 bag
imported as a recording. Their CSV files are read by :mod:`piflog.csvfiles`. They build on
:mod:`piflog.vision` (sources, detection) and :mod:`piflog.recording` (the writer).
"""
