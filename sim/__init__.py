"""Robot bodies, module specs, the directed-locomotion fitness and the PyBullet simulator.

Everything here except `simulator`, `urdf` and `video` is pure Python and numpy, so the robot's
firmware can import the body model without the simulator's dependencies.
"""
