"""A controller of your own, evaluated like the built-in ones:

    gpg-mujoco evaluate --controller examples.nearest_goal:make_controller \
        --task disks/single_integrator_5 --split validation --episodes 100

Every robot heads at full speed for the goal nearest to it, slowing to stop on it. It reads
only what docs/controllers.md lists (absolute positions, goals, the config's limits) and
returns normalised actions, so it runs unchanged on both dynamics and on any N.
"""

from __future__ import annotations

import numpy as np

from gpg_mujoco.sim.config import WorldConfig
from gpg_mujoco.sim.world import DiskWorld


def make_controller(config: WorldConfig, slow_down: float = 0.3):
    """The factory `--controller` calls with the task's config."""
    def act(obs: dict[str, np.ndarray], world: DiskWorld) -> np.ndarray:
        pos, goals = world.positions, world.goals                    # (B, N, d), (B, N, d)
        d2 = ((pos[:, :, None] - goals[:, None]) ** 2).sum(axis=-1)  # (B, robots, goals)
        target = np.take_along_axis(goals, d2.argmin(axis=2)[..., None], axis=1)
        delta = target - pos
        dist = np.linalg.norm(delta, axis=-1, keepdims=True)
        speed = config.max_speed * np.minimum(1.0, dist / slow_down)
        v_des = delta / np.maximum(dist, 1e-9) * speed                # m/s
        if config.dynamics == "single_integrator":
            return v_des / config.max_speed                           # a velocity command
        drag = config.drag / config.robot_mass                        # point mass: accelerate
        return (drag * v_des + 4.0 * (v_des - world.velocities)) / config.max_accel
    return act
