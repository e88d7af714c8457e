"""The PyBullet simulation of the modules as built, and the offline learners that search CPG weights."""
