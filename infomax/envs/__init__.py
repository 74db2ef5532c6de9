"""Environments: the seed's point navigation (pure JAX) and Brax/MJX reacher, hopper, pendulum."""

from infomax.envs.point_nav import PointNav
from infomax.envs.registry import (BACKENDS, ENV_NAMES, Env, FallPenalty, make_env,
                                   physics_positions)

__all__ = ["BACKENDS", "ENV_NAMES", "Env", "FallPenalty", "PointNav", "make_env",
           "physics_positions"]
