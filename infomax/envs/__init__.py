"""Environments: the seed's point navigation (pure JAX) and Brax/MJX reacher, hopper, pendulum."""

from infomax.envs.point_nav import PointNav
from infomax.envs.registry import (BACKENDS, ENV_NAMES, Env, FallPenalty, FullEpisodes,
                                   make_env, physics_positions, reset_envs, stagger_episodes)

__all__ = ["BACKENDS", "ENV_NAMES", "Env", "FallPenalty", "FullEpisodes", "PointNav",
           "make_env", "physics_positions", "reset_envs", "stagger_episodes"]
