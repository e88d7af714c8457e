"""The servo model between a simulated robot's commands and PyBullet's position motors (`SimConfig`'s parts:
torque-speed line, deadband, backlash, latency), run before every physics step; each part is off by default."""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

import numpy as np

from ..core.errors import SettingsError

if TYPE_CHECKING:
    from .simulator import SimConfig
    from .world import World

NO_TORQUE = 1e-12  # N m: "no torque" to PyBullet, which skips a motor given 0 and goes on reporting its last torque


class ServoModel:
    """The servo model between the commands and PyBullet's position motors, run before every physics step.

    - latency: a command reaches the servos `latency_s` after it is sent (a queue of physics steps);
    - deadband: the servo keeps its held target while a command differs from it by less than `deadband_rad`;
    - torque-speed line: the torque that drives the joint the way it turns is stall * (1 - |speed| / no-load
      speed) (the spec's torque and speed), up to stall when it brakes: a DC motor at full voltage;
    - backlash: a play of `backlash_rad` between the motor and the output. Inside the play the motor (a light
      one: it follows the servo's speed law at once) moves on its own and the output feels no torque; once it
      meets the output it pushes that way with the servo's torque and moves with the output, until it would
      have to pull (judged from the torque of the step before). The output cannot pass the motor by more than
      half the play: if it does, it pushes the motor back.
    """

    def __init__(self, world: World) -> None:
        from .world import pybullet  # as the world imported it, quietly (it imports this module)

        self._joint_states = pybullet.getJointStates
        config, n = world.config, len(world.joints)
        steps = config.latency_s * config.physics_hz
        if config.latency_s < 0 or abs(steps - round(steps)) > 1e-9:
            raise SettingsError(
                f"servo latency {config.latency_s} s is not a whole number of physics steps (1/{config.physics_hz:g} s)"
            )
        if config.deadband_rad < 0 or config.backlash_rad < 0:
            raise SettingsError(
                f"servo deadband {config.deadband_rad} and backlash {config.backlash_rad} rad must not be negative"
            )
        self.world, self.delay, self.deadband = world, int(round(steps)), config.deadband_rad
        self.line, self.half_play = config.torque_speed_line, config.backlash_rad / 2
        self.bandwidth, self.dt = config.servo_bandwidth, 1.0 / config.physics_hz
        self.stall, self.no_load = [float(v) for v in world.torque], [float(v) for v in world.speed]
        self.pending: deque[tuple[int, np.ndarray]] = deque()  # (physics step it arrives at, targets)
        self.steps = 0
        self.held = np.zeros(n)  # the target the servos act on: powered up at neutral, where the joints start
        self.motor = [0.0] * n  # the motor's side of the play, as an output angle
        self.contact = [0.0] * n  # +1 / -1: the motor pushes the output that way; 0: free in the play
        self.touch = self.half_play * (1 - 1e-6)  # the motor is at an end of the play (rounding aside)
        self.per_step = self.line or self.half_play > 0  # the torque limits or targets change every physics step
        self.limp = False
        if not self.per_step:
            world._drive(self.held, world.torque)

    @staticmethod
    def wanted(config: SimConfig) -> bool:
        """Whether any part is on (with none, the World drives PyBullet's motors directly, as it always did)."""
        return config.torque_speed_line or config.deadband_rad != 0 or config.backlash_rad != 0 or config.latency_s != 0

    def command(self, targets: np.ndarray) -> None:
        self.pending.append((self.steps + self.delay, np.array(targets, dtype=float)))

    def relax(self) -> None:
        """Unpowered: the commands on their way are lost and nothing drives the motors until the next one arrives."""
        self.pending.clear()
        self.limp = True

    def update(self) -> None:
        """Before one physics step: deliver the commands due, then set the motors' targets and torques."""
        if self.limp and not self.pending:
            self.steps += 1
            return
        arrived = False
        while self.pending and self.pending[0][0] <= self.steps:
            targets = self.pending.popleft()[1]
            self.held = np.where(np.abs(targets - self.held) >= self.deadband, targets, self.held)
            arrived, self.limp = True, False
        self.steps += 1
        if self.per_step:
            self._drive()
        elif arrived:
            self.world._drive(self.held, self.world.torque)

    def _drive(self) -> None:
        """Joint by joint in plain floats, clamped by comparisons: for a robot's 8-16 joints numpy's cost per call
        was most of the model's (as-built evaluations 1.6-1.8x the nominal one's CPU time, now 1.1-1.5x; the same
        numbers to the bit: each comparison keeps what min and max keep)."""
        world, h, touch, line, dt = self.world, self.half_play, self.touch, self.line, self.dt
        states = self._joint_states(world.robot, world.joints, physicsClientId=world.cid)
        motor, contact, bandwidth = self.motor, self.contact, self.bandwidth
        targets, forces = [], []
        for j, (position, velocity, _, torque), held, stall, no_load in zip(
            range(len(states)), states, self.held.tolist(), self.stall, self.no_load
        ):  # torque: of the step before
            if h > 0:
                c = contact[j]
                if c != 0:
                    moved = position + c * h
                else:
                    speed = bandwidth * (held - motor[j])  # the servo's law, within its no-load speed
                    speed = -no_load if -no_load > speed else speed
                    moved = motor[j] + (no_load if no_load < speed else speed) * dt
                low, high = position - h, position + h
                moved = low if low > moved else moved
                motor[j] = m = high if high < moved else moved
                offset = m - position
                # In contact the motor can only push: it lets go once the last step needed it to pull the output.
                if c == 0:
                    c = float(offset >= touch) - (offset <= -touch)
                elif torque * c < 0:
                    c = 0.0
                contact[j] = c
                push, target, engaged = c, held - offset, c != 0  # the servo law at the motor's angle
            else:
                speed = bandwidth * (held - position)
                speed = -no_load if -no_load > speed else speed
                error = (no_load if no_load < speed else speed) - velocity
                push, target, engaged = (error > 0) - (error < 0), held, True
            limit = stall if engaged else 0.0
            # PyBullet's limit holds both ways: the line's wherever the motor may drive the way the joint turns,
            # as it means to or as it did the step before; stall only where it brakes.
            if engaged and line and (push * velocity > 0 or torque * velocity > 0):
                share = 1 - abs(velocity) / no_load
                limit = stall * (0.0 if 0.0 > share else share)
            targets.append(target)
            forces.append(NO_TORQUE if NO_TORQUE > limit else limit)
        world._drive(targets, forces)
