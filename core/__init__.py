"""What the robot and the simulator share: body, module specs, topology, CPG, controller runtime and file,
trajectory, fitness, link framing, files and errors. numpy, PyYAML and the standard library only."""
