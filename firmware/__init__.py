"""The robot side: the CPG that the simulator runs too, and the controller file it executes."""
