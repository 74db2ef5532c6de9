"""The preference loop learns point_nav from about 200 oracle labels (the seed's 2-D task).

With the point_nav preset and information-gain queries, for the default goal (-1.5, 1.5, one
seed) and one moved to the other side of the box ((1, -1.5), three seeds vmapped): the greedy
policy's true return clearly beats a random policy's, it ends near the goal, and the learned
reward's maximum over positions lies near the goal: both at under half the start's distance
(the centre is 2.1 from the default goal and 1.8 from the moved one).

History: with the preset's earlier KL weight 1 the moved goal's peak was 0.54-1.89 from it over
11 runs (3 over the bound; CI failed on one, 1.89: a near-linear ridge peaking off the visited
region). With KL weight 0.1 (2026-12-17, 2 cores): default goal final distance 0.06, peak 0.10;
moved goal final 0.45 / 0.04 / 0.11, peak 0.45 / 0.00 / 0.14 (seeds 0-2, vmapped); default goal
with seeds 0-3 vmapped: final 0.00-0.14, peak 0.00-0.14 (bound 1.06). With the preset's batch
rule since 2026-12-17 (3 random rounds, then power batches): default goal final 0.30, peak 0.00;
moved goal final 0.05 / 0.03 / 0.05, peak 0.00 / 0.00 / 0.00; default goal, seeds 0-3 vmapped:
final 0.01-0.05, peak 0.00.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from infomax.envs import make_env
from infomax.envs.point_nav import grid_inputs
from infomax.loop import labels_per_round, make_cycle
from infomax.presets import preset
from infomax.rl import evaluate, make_optimizer


def _learn(goal, seeds=(0,)):
  """Runs the point_nav preset on ``goal`` for each seed (vmapped when several) and returns, per
  seed, the greedy policy's return, a uniform policy's return, the greedy policy's final distance
  to the goal, and the distance from the goal to the learned reward's peak over the box."""
  pre = preset("point_nav")
  env = make_env("point_nav", **pre.env_overrides, goal=goal)
  loop = pre.loop
  assert loop.label_budget == 200
  query = dataclasses.replace(pre.query, top_t=int(labels_per_round(loop).max()))
  optimizer = make_optimizer(env, pre.rl, pre.ppo)
  cycle = make_cycle(env, pre.rl, optimizer, loop, pre.reward, query)
  _, x = grid_inputs(env, 61)
  keys = jax.vmap(lambda s: jax.random.split(jax.random.PRNGKey(s), 3))(jnp.asarray(seeds))
  if len(seeds) == 1:  # one seed alone: ``run``'s program, not a batch of one (other floats)
    state, _ = jax.jit(cycle.run)(cycle.init(keys[0, 0]),
                                  jax.random.split(keys[0, 1], loop.num_cycles))
    states = jax.tree.map(lambda v: v[None], state)
  else:
    cycle_keys = jax.vmap(lambda k: jax.random.split(k, loop.num_cycles))(keys[:, 1])
    states, _ = jax.jit(cycle.run_seeds)(jax.vmap(cycle.init)(keys[:, 0]), cycle_keys)
  assert (np.asarray(states.queries) == 200).all()
  out = []
  for i in range(len(seeds)):
    state = jax.tree.map(lambda v: v[i], states)
    greedy = evaluate(env, lambda o, k: optimizer.mode(state.policy, o), keys[i, 2], 64)
    uniform = evaluate(env, lambda o, k: jax.random.uniform(k, o.shape[:-1] + (2,), minval=-1.0,
                                                             maxval=1.0), keys[i, 2], 64)
    r = cycle.reward_model.mean(state.reward.params, x)
    peak = np.asarray(x[jnp.argmax(r), :2])
    out.append((float(greedy["episode_return"].mean()), float(uniform["episode_return"].mean()),
                float(greedy["final_distance"].mean()),
                float(np.linalg.norm(peak - np.asarray(goal)))))
  return out


# The moved goal is marked slow (three seeds vmapped, about 4 minutes on 2 cores): the default
# run skips it, .ci/run runs it.
@pytest.mark.parametrize("goal, seeds", [((-1.5, 1.5), (0,)),
                                         pytest.param((1.0, -1.5), (0, 1, 2),
                                                      marks=pytest.mark.slow)])
def test_point_nav_learns_from_200_oracle_labels(goal, seeds):
  start = float(np.linalg.norm(np.asarray(goal)))
  for seed, (ret, random_ret, final_distance, peak_distance) in zip(seeds, _learn(goal, seeds)):
    assert ret > 0.6 * random_ret, (seed, ret, random_ret)  # returns are negative
    assert final_distance < 0.5 * start, (seed, final_distance, start)
    assert peak_distance < 0.5 * start, (seed, peak_distance, start)
