"""Servo-offset and camera/arena calibration."""
