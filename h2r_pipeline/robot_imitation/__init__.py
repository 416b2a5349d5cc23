"""Stage 2, the "how": a UR5e with suction imitates the commanded primitive in PyBullet.

Importing the package registers the env ``h2r/UR5eSuction-v0`` with Gymnasium.
"""

from __future__ import annotations

import gymnasium as gym

ENV_ID = "h2r/UR5eSuction-v0"

if ENV_ID not in gym.registry:
    # no TimeLimit wrapper: the env ends episodes at T_max itself, with the step-limit penalty
    gym.register(id=ENV_ID, entry_point="h2r_pipeline.robot_imitation.env:UR5eSuctionEnv",
                 max_episode_steps=None)
