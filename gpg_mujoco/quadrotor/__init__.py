"""Quadrotor swarms for GPG: presets, MjSpec scene, acceleration converter, batched world.

    from gpg_mujoco.quadrotor import QuadrotorConfig, QuadrotorWorld
    world = QuadrotorWorld(QuadrotorConfig.from_dict({"n_robots": 50, "goals": "cube"}))
    obs = world.reset()                       # includes the scripted take-off
    result = world.step(actions)              # actions (B, N, 3), acceleration / max_accel
"""

from gpg_mujoco.quadrotor.config import QuadrotorConfig
from gpg_mujoco.quadrotor.control import acceleration_to_commands
from gpg_mujoco.quadrotor.model import AIRSIM, CRAZYFLIE, PRESETS, QuadrotorPreset
from gpg_mujoco.quadrotor.world import QuadrotorWorld

__all__ = ["AIRSIM", "CRAZYFLIE", "PRESETS", "QuadrotorConfig", "QuadrotorPreset",
           "QuadrotorWorld", "acceleration_to_commands"]
