"""The robot as a whole: configuration, kinematics, odometry, safety, drive control,
scan capture and the command line."""
