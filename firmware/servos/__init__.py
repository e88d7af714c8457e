"""Servo outputs: one interface (`ServoBank`), one small module per backend, chosen by configuration."""
