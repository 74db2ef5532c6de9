"""Policy optimisation on a given per-step reward: PPO and TRPO as pure ``PolicyOptimizer``s."""

from infomax.policy.networks import (ActExtras, PolicyOptimizer, PolicyParams, PolicyState,
                                     make_networks)
from infomax.policy.ppo import clipped_surrogate, gae, make_ppo, ppo_loss
from infomax.policy.trpo import conjugate_gradient, gaussian_kl, make_trpo

__all__ = [
    "ActExtras", "PolicyOptimizer", "PolicyParams", "PolicyState", "clipped_surrogate",
    "conjugate_gradient", "gae", "gaussian_kl", "make_networks", "make_ppo", "make_trpo",
    "ppo_loss",
]
