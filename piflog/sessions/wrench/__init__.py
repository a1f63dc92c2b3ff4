"""The measured wrench of real sessions: ``sources`` (force/torque and robot-state sources
behind one interface: UR RTDE, CSV), ``stream`` (the thread reading one beside the frames)
and ``record`` (what a trial records of it; shared with the ROS bag import).
"""
