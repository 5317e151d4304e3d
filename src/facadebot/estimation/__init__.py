"""State estimation: the pose EKF (pure and clock-free: every measurement brings its own
time), the readers of recorded logs (ROS bags, ArduPilot .bin, MAVLink .tlog, PX4 .ulg,
NMEA) and the replay that runs the one over the other. The onboard daemon runs the same
:class:`~facadebot.estimation.ekf.PoseEkf` on live driver messages."""
