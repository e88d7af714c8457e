"""The effective friction between a robot and the floor is the module spec's coefficient, whatever it is.

Bullet multiplies the two bodies' coefficients at a contact; these tests measure the product through the
simulator's own World (its floor and its robot set-up): a flat block of a core and four bricks (one hinge,
held, clear of the floor) sliding to rest, and the same block on a floor tilted just below and just above
the angle of repose (tan theta = mu).
"""

from __future__ import annotations

import dataclasses
import math
import textwrap

import numpy as np
import pytest

from robotctl.core.body import parse_body
from robotctl.core.geometry import build_geometry
from robotctl.core.modules import load_module_set
from robotctl.sim.simulator import SimConfig
from robotctl.sim.world import World

# Wide and flat (0.215 m across, 0.060 m tall), so it slides rather than tips even at mu = 1.5.
BLOCK = """
body:
  id: Core
  type: Core
  children:
    0: {id: B0, type: FixedBrick}
    1: {id: B1, type: FixedBrick}
    2:
      id: B2
      type: FixedBrick
      children:
        1: {id: H, type: ActiveHinge}
    3: {id: B3, type: FixedBrick}
"""
G = 9.81
CONFIG = SimConfig()


def block_world(mu: float) -> World:
    """The block at rest on the World's floor, with the spec's friction set to `mu`."""
    spec = dataclasses.replace(load_module_set("v1"), friction=mu)
    world = World(build_geometry(parse_body(textwrap.dedent(BLOCK), source="block.yaml"), spec), CONFIG, 0.02)
    world.set_targets(np.zeros(1))  # hold the hinge
    for _ in range(25):
        world.advance()
    return world


@pytest.mark.parametrize("mu", [0.5, 1.0, 1.5])
def test_a_sliding_block_decelerates_at_mu_g(mu):
    world = block_world(mu)
    try:
        c, dt = world.client, 1.0 / CONFIG.physics_hz
        v0 = 1.0
        c.resetBaseVelocity(world.robot, [v0, 0.0, 0.0], [0.0, 0.0, 0.0])
        velocities = [v0]
        while velocities[-1] > 0.1 * v0:
            c.stepSimulation()
            velocities.append(c.getBaseVelocity(world.robot)[0][0])
        deceleration = (velocities[0] - velocities[-1]) / ((len(velocities) - 1) * dt)
        assert deceleration == pytest.approx(mu * G, rel=0.02)
        for _ in range(50):  # it comes to rest and stays there
            c.stepSimulation()
        assert abs(c.getBaseVelocity(world.robot)[0][0]) < 1e-3
    finally:
        world.close()


@pytest.mark.parametrize("mu", [0.5, 1.0, 1.5])
@pytest.mark.parametrize("factor", [0.95, 1.05])
def test_a_block_on_a_slope_slides_above_tan_theta_equals_mu(mu, factor):
    """Gravity tilted by theta is the floor tilted by theta: below tan theta = mu the block holds, above it
    slides with the acceleration g (sin theta - mu cos theta)."""
    world = block_world(mu)
    try:
        theta = math.atan(factor * mu)
        world.client.setGravity(G * math.sin(theta), 0.0, -G * math.cos(theta))
        start = world.core_pose()[0]
        duration = 0.5
        for _ in range(int(round(duration / 0.02))):
            world.advance()
        moved = world.core_pose()[0] - start
        if factor < 1:
            assert abs(moved) < 1e-4
        else:
            expected = 0.5 * G * (math.sin(theta) - mu * math.cos(theta)) * duration**2
            assert moved == pytest.approx(expected, rel=0.03)
    finally:
        world.close()
