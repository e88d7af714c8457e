"""robotd, the daemon on the robot's Raspberry Pi: the controller runtime at a fixed rate, servo backends, the link."""
