"""The onboard daemon: the supervisor and its task table, the in-process topics, and the
tasks that wire the drivers, the pose EKF, the planner, the navigator, capture, the
failsafes and the ground-station link to each other."""
