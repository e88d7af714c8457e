"""The virtual lab (`robotctl lab`): simulated robot bodies in one real-time arena, each driven by a real robotd
through its `lab` servo backend, so the robot tools work without hardware (docs/lab.md)."""
