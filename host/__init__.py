"""`robotctl`, the command line over the library, and the host-side code it runs: the robot link, uploads,
camera tracking, real trials, reports, and calibration (servos, camera, arena)."""
