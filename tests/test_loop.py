"""The preference cycle: label schedule known answers, exact budget, seeds, CLI resume."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from infomax.config import LoopConfig, QueryConfig, RewardConfig
from infomax.envs import make_env
from infomax.loop import labels_per_round, make_cycle
from infomax.presets import preset
from infomax.rl import make_optimizer


def test_labels_per_round_known_answers():
  # 10 labels over ceil(9 / 3) = 3 rounds: 10/3 = 3.33 each -> floor 3, 3, 3 and the one left
  # over goes to the largest remainder (a tie; the first round).
  assert labels_per_round(LoopConfig(num_cycles=9, label_budget=10, label_every=3,
                                     schedule="constant")).tolist() == [4, 3, 3]
  # anneal, 4 rounds, c = 0.25 * 4 = 1: weights 1/1, 1/2, 1/3, 1/4 (sum 25/12), budget 25:
  # shares 12, 6, 4, 3 exactly.
  assert labels_per_round(LoopConfig(num_cycles=4, label_budget=25, label_every=1,
                                     schedule="anneal")).tolist() == [12, 6, 4, 3]
  out = labels_per_round(LoopConfig(num_cycles=37, label_budget=101, label_every=4))
  assert out.sum() == 101 and len(out) == 10 and (np.diff(out) <= 0).all()


def _small_cycle(num_cycles=6, budget=12, scheme="random", top_t=None, normalize_inputs=False,
                 hidden_obs=(), explore_fraction=0.0, model="bnn", critic_refit_epochs=0,
                 **query_overrides):
  pre = preset("point_nav")
  env = make_env("point_nav", **pre.env_overrides)
  rl = dataclasses.replace(pre.rl, num_envs=8, unroll_length=20)
  opt = make_optimizer(env, rl, dataclasses.replace(pre.ppo, num_minibatches=2))
  loop = LoopConfig(num_cycles=num_cycles, label_budget=budget, label_every=2,
                    schedule="constant", reward_fit_steps=5,
                    explore_fraction=explore_fraction,
                    critic_refit_epochs=critic_refit_epochs)
  top_t = top_t or int(labels_per_round(loop).max())
  query = QueryConfig(scheme=scheme, segment_length=10, num_candidates=16, top_t=top_t,
                      num_samples=2, **query_overrides)
  return make_cycle(env, rl, opt, loop, RewardConfig(model=model, batch_size=8, num_samples=2,
                                                    normalize_inputs=normalize_inputs,
                                                    hidden_obs=hidden_obs), query)


def test_take_feature_norm_known_answer_then_frozen():
  from infomax.loop import init_feature_norm, take_feature_norm

  obs = jnp.array([[[1.0, 5.0]], [[3.0, 5.0]]])           # [T = 2, B = 1, obs = 2]
  norm = jax.jit(take_feature_norm)(init_feature_norm(2), obs)
  np.testing.assert_allclose(norm.mean, [2.0, 5.0])
  np.testing.assert_allclose(norm.std, [1.0, 1e-3])       # the constant feature hits the floor
  assert bool(norm.ready)
  again = take_feature_norm(norm, obs * 10.0)              # taken once, never updated
  np.testing.assert_allclose(again.mean, norm.mean)
  np.testing.assert_allclose(again.std, norm.std)


def test_reward_view_input_clip_known_answer():
  """r_hat's input: standardised, clipped to +-input_clip, hidden entries zeroed after."""
  from typing import NamedTuple

  from infomax.loop import FeatureNorm, reward_view

  class Batch(NamedTuple):  # the two fields of a Transition that reward_view reads
    obs: jax.Array
    action: jax.Array

  norm = FeatureNorm(mean=jnp.array([2.0, 5.0, 0.0]), std=jnp.array([1.0, 1e-3, 1.0]),
                     ready=jnp.ones((), bool))
  obs = jnp.array([[[1.0, 5.001, 7.0]], [[3.0, 4.9, -0.5]]])  # [T = 2, B = 1, obs = 3]
  data = Batch(obs=obs, action=jnp.ones((2, 1, 1)))
  cfg = RewardConfig(normalize_inputs=True, input_clip=5.0, hidden_obs=(0,), use_action=False)
  seen = jax.jit(lambda d, n: reward_view(d, n, cfg))(data, norm)
  # (5.001 - 5) / 1e-3 = 1; (4.9 - 5) / 1e-3 = -100 -> -5; 7 -> 5; entry 0 hidden.
  np.testing.assert_allclose(seen.obs, [[[0.0, 1.0, 5.0]], [[0.0, -5.0, -0.5]]], rtol=1e-3)
  np.testing.assert_array_equal(seen.action, 0.0)
  plain = reward_view(data, norm, dataclasses.replace(cfg, input_clip=None))
  np.testing.assert_allclose(plain.obs[1, 0, 1], -100.0, rtol=1e-3)
  with pytest.raises(ValueError, match="input_clip"):
    RewardConfig(input_clip=5.0)                           # nothing standardised to clip


def test_cycle_uses_exactly_its_budget_and_seeds_match():
  # Input standardisation on (RewardConfig.normalize_inputs), which the MJX presets use.
  cycle = _small_cycle(normalize_inputs=True)
  keys = jax.random.split(jax.random.PRNGKey(0), 2)
  cycle_keys = jax.vmap(lambda k: jax.random.split(k, 6))(jax.random.split(jax.random.PRNGKey(1), 2))
  states = jax.jit(jax.vmap(cycle.init))(keys)
  run_seeds = jax.jit(cycle.run_seeds)
  final, metrics = run_seeds(states, cycle_keys)
  # 12 labels over 3 rounds (cycles 0, 2, 4), 4 each; the oracle never says can't-tell.
  np.testing.assert_array_equal(final.queries, [12, 12])
  np.testing.assert_array_equal(metrics["queries"][0], [4, 4, 8, 8, 12, 12])
  np.testing.assert_array_equal(final.labels.count, [12, 12])
  # Labelling rounds report diagnostics, other cycles NaN.
  acc = np.asarray(metrics["heldout_accuracy"][0])
  assert np.isnan(acc[1::2]).all() and np.isfinite(np.asarray(metrics["reward_loss"][0, ::2])).all()
  assert np.isnan(np.asarray(metrics["explore_share"])).all()   # no exploration branch
  # tie_share is the round's share of ties among its kept labels: rounds 0, 1, 2 wrote buffer
  # entries 0-3, 4-7, 8-11 (no can't-tell), so it is read back from the stored mu.
  mu = np.asarray(final.labels.mu[0, :12]).reshape(3, 4, 2)
  np.testing.assert_allclose(np.asarray(metrics["tie_share"][0, ::2]),
                             (mu[..., 0] == mu[..., 1]).mean(-1))
  gap = np.asarray(metrics["asked_return_gap"][0])
  assert (gap[::2] >= 0).all() and np.isnan(gap[1::2]).all()
  scale = np.asarray(metrics["reward_scale"])
  assert np.isfinite(scale).all() and (scale > 0).all()
  # Seed 1 run alone (not vmapped) matches its slot in the vmapped run.
  alone, m_alone = jax.jit(cycle.run)(jax.tree.map(lambda x: x[1], states), cycle_keys[1])
  for a, b in zip(jax.tree.leaves(alone.reward.params), jax.tree.leaves(final.reward.params)):
    np.testing.assert_allclose(a, b[1], rtol=2e-4, atol=1e-5)
  np.testing.assert_allclose(m_alone["episode_return"], metrics["episode_return"][1], rtol=1e-4)
  assert run_seeds._cache_size() == 1
  # The statistics were taken from the first rollout: point_nav starts at the centre and moves
  # at most 0.1 a step, so 20 steps stay within 2 of it and the std is well under 1.
  assert np.asarray(final.feature_norm.ready).all()
  assert (np.asarray(final.feature_norm.std) < 1.0).all()
  assert (np.abs(np.asarray(final.feature_norm.mean)) < 2.0).all()


def test_hidden_obs_and_exploration_candidates():
  # point_nav's y hidden from r_hat (RewardConfig.hidden_obs), and an exploration branch of all
  # 8 envs (LoopConfig.explore_fraction): one labelling round of 4 labels, in one program.
  cycle = _small_cycle(num_cycles=2, budget=4, hidden_obs=(1,), explore_fraction=1.0)
  state = cycle.init(jax.random.PRNGKey(0))
  final, metrics = jax.jit(cycle.run)(state, jax.random.split(jax.random.PRNGKey(1), 2))
  seg = np.asarray(jnp.concatenate([final.labels.seg1[:4], final.labels.seg2[:4]]))  # [8, T, 4]
  assert int(final.labels.count) == 4
  assert (seg[..., 1] == 0).all() and seg[..., 0].std() > 0.01   # x moves, y is never seen
  # Half the candidate windows come from the branch, whose actions are uniform in [-0.2, 0.2];
  # the policy's (tanh-Gaussian, std ~0.7) put all 20 of a segment's action entries there with
  # probability ~1e-9, so a small segment is one of the branch's.
  small = (np.abs(seg[..., 2:]) <= 0.2 + 1e-6).all(axis=(1, 2))
  assert small.any(), small
  # The loop's own count of the asked segments that came from the branch agrees (cycle 0 is the
  # labelling round, cycle 1 is not); the candidates' share is a fraction of the 16 windows.
  share, pool = np.asarray(metrics["explore_share"]), np.asarray(metrics["explore_candidates"])
  np.testing.assert_allclose(share[0], small.mean())
  assert 0 < pool[0] < 1 and float(pool[0] * 16).is_integer(), pool
  assert np.isnan(share[1]) and np.isnan(pool[1])


def test_exploration_branch_from_reset_states_warns():
  # point_nav's preset: 50-step unrolls of 50-step episodes, so every unroll ends at the time
  # limit and the branch would always start at the box's centre. Building only (no compile).
  pre = preset("point_nav")
  env = make_env("point_nav", **pre.env_overrides)
  loop = LoopConfig(num_cycles=4, label_budget=4, label_every=2, explore_fraction=0.5)
  query = QueryConfig(segment_length=10, num_candidates=16, top_t=4)
  for unroll, lead, warns in ((50, 0, True), (100, 0, True), (20, 0, False), (60, 0, False),
                             (50, 25, False)):          # the lead moves the branch's start
    rl = dataclasses.replace(pre.rl, num_envs=8, unroll_length=unroll)
    loop = dataclasses.replace(loop, explore_lead=lead)
    opt = make_optimizer(env, rl, dataclasses.replace(pre.ppo, num_minibatches=2))
    with warnings.catch_warnings(record=True) as caught:
      warnings.simplefilter("always")
      make_cycle(env, rl, opt, loop, RewardConfig(), query)
    hits = [w for w in caught if "exploration branch starts from a reset" in str(w.message)]
    assert bool(hits) == warns, (unroll, [str(w.message) for w in caught])
    if warns:
      assert f"unroll_length={unroll}" in str(hits[0].message)


def test_explore_branch_known_answers():
  # loop.explore_branch on point_nav, 8 envs of 6-step unrolls, half of them branching with
  # uniform actions of half-width 0.1: the policy's columns pass through unchanged; the branch's
  # actions are the known uniform draws of collect's per-step keys; with a lead of 3 steps the
  # branch starts where 3 policy steps from the unroll's end states lead (a slow reference).
  from infomax.loop import explore_branch
  from infomax.rollout import collect

  pre = preset("point_nav")
  env = make_env("point_nav", **pre.env_overrides)
  rl = dataclasses.replace(pre.rl, num_envs=8, unroll_length=6)
  opt = make_optimizer(env, rl, dataclasses.replace(pre.ppo, num_minibatches=2))
  policy = opt.init(jax.random.PRNGKey(0))
  act = lambda o, k: opt.act(policy, o, k)  # noqa: E731
  end, data = jax.jit(lambda s, k: collect(env, act, s, k, 6))(
      env.reset(jax.random.split(jax.random.PRNGKey(1), 8)), jax.random.PRNGKey(2))
  key = jax.random.PRNGKey(3)
  first4 = jax.tree.map(lambda x: x[:4], end)
  for lead in (0, 3):
    loop = LoopConfig(explore_fraction=0.5, explore_scale=0.1, explore_lead=lead)
    both = jax.jit(lambda s, d, k: explore_branch(env, act, loop, s, d, k))(end, data, key)
    assert both.obs.shape == (6, 12, env.observation_size) and both.done.shape == (6, 12)
    for a, b in zip(jax.tree.leaves(jax.tree.map(lambda x: x[:, :8], both)),
                    jax.tree.leaves(data)):
      np.testing.assert_array_equal(a, b)
    step_keys = jax.random.split(key, 6)
    want = 0.1 * jax.vmap(lambda k: jax.random.uniform(k, (4, env.action_size), minval=-1.0,
                                                       maxval=1.0))(step_keys)
    np.testing.assert_allclose(both.action[:, 8:], want, rtol=1e-6)
    assert (np.asarray(both.log_prob[:, 8:]) == 0).all()
    assert all((np.asarray(p[:, 8:]) == 0).all() for p in jax.tree.leaves(both.dist_params))
    start = (first4 if not lead else
             collect(env, act, first4, jax.random.fold_in(key, 1), lead)[0])
    np.testing.assert_allclose(both.obs[0, 8:], start.obs, rtol=1e-6)
  # The lead moved the start: the policy's steps are not the unroll's end.
  assert not np.allclose(start.obs, first4.obs)


def test_joint_batch_builds_with_random_warmup_rounds():
  # The warm-up rounds' selector is the scheme's config with scheme="random"; joint_batch must be
  # switched off there, or QueryConfig rejects it (building only, no compile).
  cycle = _small_cycle(num_cycles=4, budget=8, scheme="infogain", model="laplace",
                       joint_batch=True, random_rounds=1)
  assert cycle.selector is not None


def test_cycle_with_the_bayesian_last_layer():
  # RewardConfig.model="laplace" with its closed-form information gain: two rounds of 4 labels
  # in one program; the output weights' covariance is refitted after each fit, so it ends
  # narrower than the prior (every labelled direction shrinks it) and still positive definite.
  from infomax.reward.laplace import prior_precision

  cycle = _small_cycle(num_cycles=4, budget=8, scheme="infogain", model="laplace")
  state = cycle.init(jax.random.PRNGKey(0))
  final, metrics = jax.jit(cycle.run)(state, jax.random.split(jax.random.PRNGKey(1), 4))
  assert int(final.labels.count) == 8
  cov = np.asarray(final.reward.params.scale @ final.reward.params.scale.T, np.float64)
  prior_var = 1.0 / prior_precision(0.2, 1.0)
  eig = np.linalg.eigvalsh(cov)
  assert eig.min() > 0 and eig.max() <= prior_var * (1 + 1e-4)
  assert eig.min() < 0.5 * prior_var, eig.min()
  assert np.isfinite(np.asarray(metrics["reward_loss"][::2])).all()


def test_random_rounds_ask_random_pairs_then_the_scheme():
  # QueryConfig.random_rounds=1: the first round (cycle 0) asks what the random scheme asks,
  # with the same keys, so the same 4 labels; the second (cycle 2) is information gain's.
  def labels(scheme, **kw):
    cycle = _small_cycle(num_cycles=4, budget=8, scheme=scheme, **kw)
    state = cycle.init(jax.random.PRNGKey(0))
    final, _ = jax.jit(cycle.run)(state, jax.random.split(jax.random.PRNGKey(1), 4))
    assert int(final.labels.count) == 8
    return np.asarray(final.labels.seg1[:8]), np.asarray(final.labels.seg2[:8])

  warm, rand, ig = labels("infogain", random_rounds=1), labels("random"), labels("infogain")
  for a, b in zip(warm, rand):
    np.testing.assert_array_equal(a[:4], b[:4])
  assert not np.array_equal(warm[0][4:], rand[0][4:])
  assert not np.array_equal(warm[0][:4], ig[0][:4])


def test_random_share_rounds_limits_the_share_to_the_first_scheme_rounds():
  # BALD over an ensemble's members (no key in its scores), half of each batch random; with
  # random_share_rounds=1 only the first round mixes. Round 0 (4 labels) is the same in both,
  # so is everything up to round 1's scores; there the limited run asks BALD's top 4, and the
  # mixed run's scheme slots 0 and 2 hold the first two of them (candidates.mix_random).
  def labels(**kw):
    cycle = _small_cycle(num_cycles=4, budget=8, scheme="bald", model="ensemble",
                         random_share=0.5, **kw)
    state = cycle.init(jax.random.PRNGKey(0))
    final, _ = jax.jit(cycle.run)(state, jax.random.split(jax.random.PRNGKey(1), 4))
    assert int(final.labels.count) == 8
    return np.concatenate([final.labels.seg1[:8], final.labels.seg2[:8]], axis=-1)

  mixed, limited = labels(), labels(random_share_rounds=1)
  np.testing.assert_array_equal(limited[:4], mixed[:4])
  np.testing.assert_array_equal(limited[4:6], mixed[4:7:2])
  assert not np.array_equal(limited[4:], mixed[4:])


def test_as_random_scheme_runs_random_querying_inside_the_schemes_program():
  # Two seeds of one infogain program, the second set by as_random_scheme, both from the same
  # key: the second asks what a random-scheme cycle asks from that key (same labels over two
  # rounds, so the same policy and reward in between), the first asks other pairs.
  from infomax import as_random_scheme

  def run(cycle, states):
    keys = jnp.stack([jax.random.split(jax.random.PRNGKey(1), 4)] * states.cycle.shape[0])
    final, _ = jax.jit(cycle.run_seeds)(states, keys)
    assert (np.asarray(final.labels.count) == 8).all()
    return np.asarray(final.labels.seg1[:, :8]), np.asarray(final.labels.seg2[:, :8])

  ig = _small_cycle(num_cycles=4, budget=8, scheme="infogain")
  start = jax.vmap(ig.init)(jnp.stack([jax.random.PRNGKey(0)] * 2))
  assert np.asarray(start.random_rounds).tolist() == [0, 0]
  start = start._replace(random_rounds=start.random_rounds.at[1].set(
      as_random_scheme(ig.init(jax.random.PRNGKey(0))).random_rounds))
  mixed = run(ig, start)
  rand = _small_cycle(num_cycles=4, budget=8, scheme="random")
  alone = run(rand, jax.vmap(rand.init)(jnp.stack([jax.random.PRNGKey(0)])))
  for a, b in zip(mixed, alone):
    np.testing.assert_allclose(a[1], b[0], rtol=1e-5, atol=1e-6)
  assert not np.allclose(mixed[0][0, :4], mixed[0][1, :4])   # round 0: same candidates


def test_critic_refit_runs_on_the_cycle_after_each_round():
  # Rounds at cycles 0, 2, 4 (label_every 2): the refit runs at 1, 3 and 5, before each
  # cycle's PPO update, and nowhere else.
  plain, refit = _small_cycle(), _small_cycle(critic_refit_epochs=3)
  key, keys = jax.random.PRNGKey(0), jax.random.split(jax.random.PRNGKey(1), 6)
  s_plain, m_plain = jax.jit(plain.run)(plain.init(key), keys)
  s_refit, m_refit = jax.jit(refit.run)(refit.init(key), keys)
  loss = np.asarray(m_refit["refit_value_loss"])
  assert np.isfinite(loss[1::2]).all() and (loss[1::2] > 0).all() and np.isnan(loss[::2]).all()
  assert "refit_value_loss" not in m_plain
  # Cycle 0 has no refit, and the refit's key is folded from the update's: the first cycle is
  # the same step in both programs; the refit at cycle 1 changes the value network.
  one_plain, _ = jax.jit(plain.step)(plain.init(key), keys[0])
  one_refit, _ = jax.jit(refit.step)(refit.init(key), keys[0])
  for a, b in zip(jax.tree.leaves(one_plain.policy.params), jax.tree.leaves(one_refit.policy.params)):
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
  np.testing.assert_array_equal(m_plain["queries"], m_refit["queries"])
  np.testing.assert_allclose(m_plain["value_loss"][0], m_refit["value_loss"][0], rtol=1e-4)
  assert not np.allclose(np.asarray(m_plain["value_loss"][1]), np.asarray(m_refit["value_loss"][1]))
  with pytest.raises(ValueError, match="critic_refit_epochs=-1 is invalid"):
    LoopConfig(critic_refit_epochs=-1)
  with pytest.raises(ValueError, match="critic_refit_epochs=3 needs an optimiser with fit_value"):
    pre = preset("point_nav")
    make_cycle(make_env("point_nav"), pre.rl, refit.optimizer._replace(fit_value=None),
               LoopConfig(num_cycles=4, label_budget=4, label_every=2, critic_refit_epochs=3),
               RewardConfig(), dataclasses.replace(pre.query, top_t=4))


def test_inconsistent_config_names_the_value():
  with pytest.raises(ValueError, match="top_t"):
    _small_cycle(budget=40, top_t=3)
  with pytest.raises(ValueError, match="hidden_obs"):
    _small_cycle(hidden_obs=(2,))                                # point_nav's obs has 2 entries
  with pytest.raises(ValueError, match="hidden_obs"):
    RewardConfig(hidden_obs=(1, 1))
  with pytest.raises(ValueError, match="explore_fraction"):
    LoopConfig(explore_fraction=1.5)
  # round(fraction x num_envs), at least one when above 0.
  assert [LoopConfig(explore_fraction=f).explore_envs(256) for f in (0.0, 0.001, 0.5, 1.0)] == \
      [0, 1, 128, 256]
  with pytest.raises(ValueError, match="explore_scale"):
    LoopConfig(explore_scale=0.0)
  with pytest.raises(ValueError, match="explore_lead=-1 is invalid"):
    LoopConfig(explore_lead=-1)


def _cli(out, *extra):
  cmd = [sys.executable, "-m", "infomax.run", "--env", "point_nav", "--query", "random",
         "--cycles", "8", "--labels", "16", "--label-every", "2", "--num-envs", "8",
         "--unroll-length", "20", "--segment-length", "10", "--candidates", "16", "--chunk", "2", "--no-progress", "--out", str(out), *extra]
  return cmd


@pytest.mark.slow  # 86 s on one core; .ci/run runs the slow set after the default one.
def test_cli_kill9_and_resume_is_bit_identical(tmp_path):
  a, b = tmp_path / "a", tmp_path / "b"
  subprocess.run(_cli(a), check=True, capture_output=True, timeout=600)
  proc = subprocess.Popen(_cli(b), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
  ckpt = b / "checkpoints"
  deadline = time.time() + 600
  while time.time() < deadline and not (ckpt.exists() and any(p.name.isdigit() for p in ckpt.iterdir())):
    time.sleep(0.2)
  os.kill(proc.pid, signal.SIGKILL)
  proc.wait()
  done = sorted(int(p.name) for p in ckpt.iterdir() if p.name.isdigit())
  assert done and done[-1] < 8, done  # killed mid-run
  subprocess.run([sys.executable, "-m", "infomax.run", "--resume", str(b), "--no-progress"], check=True,
                 capture_output=True, timeout=600)
  # Everything but the wall clock of each row (``wall_s``) must be bit-identical.
  untimed = lambda r: {k: v for k, v in r.items() if k != "wall_s"}  # noqa: E731
  ra = [untimed(json.loads(l)) for l in open(a / "metrics.jsonl")]
  rb = [untimed(json.loads(l)) for l in open(b / "metrics.jsonl")]
  assert all("wall_s" in json.loads(l) for l in open(b / "metrics.jsonl"))
  assert [r["cycle"] for r in rb] == list(range(1, 9))
  assert ra == rb
  sa, sb = json.load(open(a / "summary.json")), json.load(open(b / "summary.json"))
  assert sa["eval_return_per_seed"] == sb["eval_return_per_seed"]


def test_cli_sigterm_saves_then_exits(tmp_path):
  out = tmp_path / "run"
  proc = subprocess.Popen(_cli(out, "--checkpoint-every", "100"), stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, text=True)
  metrics = out / "metrics.jsonl"
  deadline = time.time() + 600
  while time.time() < deadline and not (metrics.exists() and metrics.stat().st_size > 0):
    time.sleep(0.2)
  # A checkpoint every 100 chunks means none before the end unless SIGTERM forces one.
  proc.send_signal(signal.SIGTERM)
  _, err = proc.communicate(timeout=600)
  assert proc.returncode == 143, err
  assert "received SIGTERM" in err and "--resume" in err
  saved = [int(p.name) for p in (out / "checkpoints").iterdir() if p.name.isdigit()]
  assert len(saved) == 1 and 2 <= saved[0] < 8


def test_cli_nan_stops_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch, capsys):
  """Parameters turned NaN in cycles 5-6 stop the run (exit 1) with a message naming the cycles;
  the checkpoint of cycle 4 stays the latest and holds finite values."""
  import infomax.loop
  from infomax import checkpoint
  from infomax import run as cli

  real = infomax.loop.make_cycle

  def poisoned(*args, **kwargs):
    cycle = real(*args, **kwargs)

    def run_seeds(states, keys):
      states, metrics = cycle.run_seeds(states, keys)
      bad = states.cycle[0] > 4
      params = jax.tree.map(lambda x: jnp.where(bad, jnp.nan, x), states.policy.params)
      return states._replace(policy=states.policy._replace(params=params)), metrics

    return cycle._replace(run_seeds=run_seeds)

  monkeypatch.setattr(infomax.loop, "make_cycle", poisoned)
  out = tmp_path / "run"
  assert cli.main(_cli(out, "--checkpoint-every", "1")[3:]) == 1
  err = capsys.readouterr().err
  assert "non-finite parameters in cycles 5-6" in err and "(cycle 4) is kept" in err, err
  ckpt = out / "checkpoints"
  assert checkpoint.latest_step(str(ckpt)) == 4
  rows = [json.loads(l) for l in open(out / "metrics.jsonl")]
  assert [r["cycle"] for r in rows] == [1, 2, 3, 4]


def test_config_override_reads_the_field_type_and_validates():
  from infomax.config import PPOConfig, QueryConfig, RewardConfig, override

  r = override(RewardConfig(), "kl_weight", "0.25")
  assert r.kl_weight == 0.25 and isinstance(r.kl_weight, float)
  assert override(RewardConfig(), "use_action", "false").use_action is False
  assert override(RewardConfig(), "hidden", "(32, 16)").hidden == (32, 16)
  assert override(QueryConfig(), "num_pairs", "100").num_pairs == 100
  # An optional field goes back to None (the seed's top t from a preset's power batches).
  assert override(QueryConfig(power_beta=1.0), "power_beta", "none").power_beta is None
  assert override(QueryConfig(power_beta=1.0), "power_beta", "None").power_beta is None
  with pytest.raises(ValueError, match="'none' is not a float"):
    override(RewardConfig(), "kl_weight", "none")               # not optional
  p = override(PPOConfig(), "network.min_std", "0.05")
  assert p.network.min_std == 0.05 and p.learning_rate == PPOConfig().learning_rate
  with pytest.raises(ValueError, match="no field 'klw'; valid: .*kl_weight"):
    override(RewardConfig(), "klw", "1")
  with pytest.raises(ValueError, match="'abc' is not a float"):
    override(RewardConfig(), "kl_weight", "abc")
  with pytest.raises(ValueError, match="not a bool"):
    override(RewardConfig(), "use_action", "maybe")
  q = override(QueryConfig(scheme="bald", random_rounds=4, random_share=0.5),
               "random_share_rounds", "2")
  assert q.random_share_rounds == 2
  from infomax import run as cli
  assert cli._batch_rule(q) == ("random pairs in the first 4 round(s), then bald, the top t by "
                                "score, a share 0.5 of each batch random in its first 2 round(s)")


def test_cli_set_overrides_reach_the_configs_and_bad_ones_exit_2(capsys):
  from infomax import run as cli

  args = cli.build_parser().parse_args(
      ["--env", "point_nav", "--num-envs", "8", "--cycles", "4", "--labels", "8",
       "--set", "reward.kl_weight=0.25", "--set", "loop.reward_fit_steps=7",
       "--set", "query.num_candidates=12", "--set", "env.episode_length=30",
       "--set", "algo.learning_rate=5e-4"])
  setup = cli._Setup(args)
  assert setup.reward.kl_weight == 0.25 and setup.loop.reward_fit_steps == 7
  assert setup.query.num_candidates == 12 and setup.algo_cfg.learning_rate == 5e-4
  assert setup.env_overrides["episode_length"] == 30
  assert [cli._literal(t) for t in ("false", "True", "none", "0.5", "abc")] == [
      False, True, None, 0.5, "abc"]
  assert setup.record(args)["reward"]["kl_weight"] == 0.25
  for bad, message in ((["--set", "foo.x=1"], "unknown section 'foo'; valid: env, rl"),
                       (["--set", "reward.kl_weight"], "expected SECTION.FIELD=VALUE"),
                       (["--set", "reward.klw=1"], "--set reward.klw=1: RewardConfig has no field"),
                       (["--true-reward", "--set", "loop.reward_fit_steps=1"], "--true-reward")):
    assert cli.main(["--env", "point_nav", *bad]) == 2
    assert message in capsys.readouterr().err
