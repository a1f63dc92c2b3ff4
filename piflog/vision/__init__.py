"""Vision at the robot: camera sources, calibration, ArUco marker poses (CLAHE first) and
PBVS. The real-session loop and the ROS bag import are in :mod:`piflog.sessions`.

Conventions: poses are in OpenCV camera axes (x right, y down, z forward), metres, quaternions
x, y, z, w; a marker's own frame has x right, y up (as printed) and z out of the marker, towards
the camera that sees it.
"""
