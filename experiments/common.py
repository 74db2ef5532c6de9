"""Shared pieces of the figure scripts: building a run from a preset, running it in chunks with an
evaluation of the policy's true return between chunks, interval statistics, the reward landscape,
JSON and plotting helpers.

Everything here drives the library's pure pieces from the host (``Cycle.run_seeds``,
``Trainer.run_seeds``, ``rl.evaluate``); nothing in ``infomax`` is changed by these scripts.
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import math
import os
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from infomax.config import override
from infomax.envs import make_env, point_nav
from infomax.labelers import teacher_preset
from infomax.loop import as_random_scheme, labels_per_round, make_cycle
from infomax.presets import preset
from infomax.rl import evaluate, make_optimizer, make_trainer

ENVS = ("point_nav", "reacher", "pendulum", "hopper")
SCHEMES = ("infogain", "bald", "epig", "random", "ensemble")
COLORS = {"infogain": "C0", "bald": "C1", "random": "C2", "ensemble": "C3", "epig": "C4"}
"""Matplotlib colour of each query scheme in the figures."""


def log(*parts: Any) -> None:
  """Progress to stdout, flushed (a long run shows where it is)."""
  print(time.strftime("%H:%M:%S"), *parts, flush=True)


def command_line(argv: list[str] | None = None) -> str:
  """The arguments (default ``sys.argv``) as one line, each absolute path cut to its last part:
  a result records the command, not the folders of the machine it ran on."""
  argv = sys.argv if argv is None else argv
  return " ".join(os.path.basename(a) if os.path.isabs(a) else a for a in argv)


def stored(path: str) -> str | None:
  """The file that holds ``path``'s JSON: ``path`` itself or, where only that exists, ``path +
  ".gz"`` (the large results under ``experiments/results/`` are committed gzipped, see
  experiments/README.md); None where neither exists."""
  for file in (path, path + ".gz"):
    if os.path.isfile(file):
      return file
  return None


def load_json(path: str) -> Any:
  """The JSON at ``path``, read from ``path`` or from its gzipped copy ``path + ".gz"``
  (``stored``). Raises FileNotFoundError naming both where neither exists."""
  file = stored(path)
  if file is None:
    raise FileNotFoundError(f"{path}: no such file (nor {path}.gz)")
  with (gzip.open(file, "rt") if file.endswith(".gz") else open(file)) as f:
    return json.load(f)


def save_json(path: str, obj: Any) -> None:
  """Writes ``obj`` atomically (a killed run never leaves half a file). Where only the gzipped
  copy ``path + ".gz"`` exists, that copy is rewritten instead, still gzipped."""
  if not os.path.isfile(path) and os.path.isfile(path + ".gz"):
    path += ".gz"
  tmp = path + ".tmp"
  if path.endswith(".gz"):  # no name or time in the header: the same JSON, the same bytes
    with open(tmp, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw,
                                               compresslevel=9, mtime=0) as gz:
      gz.write(json.dumps(obj, indent=1, default=float).encode())
  else:
    with open(tmp, "w") as f:
      json.dump(obj, f, indent=1, default=float)
  os.replace(tmp, path)


def versions() -> dict[str, str]:
  import importlib.metadata as md

  out = {"python": sys.version.split()[0], "device": str(jax.devices()[0]),
         "device_kind": jax.devices()[0].device_kind,
         "platform": jax.devices()[0].platform, "device_count": jax.device_count()}
  for name in ("jax", "jaxlib", "brax", "mujoco", "mujoco-mjx", "flax", "optax"):
    try:
      out[name] = md.version(name)
    except md.PackageNotFoundError:
      pass
  return out


# ---------------------------------------------------------------------------------------------
# Building a run


@dataclasses.dataclass(frozen=True)
class RunSpec:
  """What one figure run is: an env preset, a query scheme and the knobs the scripts expose.

  ``scale`` multiplies the preset's cycles and label budget (so the label schedule keeps its
  shape); ``num_envs`` / ``candidates`` / ``query`` override the preset when given; ``loop``,
  ``reward`` and ``teacher`` are ``"FIELD=VALUE"`` overrides of its ``LoopConfig`` /
  ``RewardConfig`` / the oracle's ``TeacherConfig`` (dotted fields and values as
  ``infomax.config.override`` reads them, e.g. ``explore_fraction=0.5``, ``mistake_prob=0.1``),
  applied after the scaling.
  """

  env: str
  scheme: str = "infogain"
  scale: float = 1.0
  num_envs: int | None = None
  candidates: int | None = None
  eval_points: int = 12
  query: dict = dataclasses.field(default_factory=dict)
  backend: str = "mjx"
  loop: tuple[str, ...] = ()
  reward: tuple[str, ...] = ()
  teacher: tuple[str, ...] = ()


def apply_overrides(cfg, items, flag: str):
  """``cfg`` with each ``"FIELD=VALUE"`` of ``items`` applied (``infomax.config.override``).

  Raises:
    SystemExit: naming the item, for a malformed one, an unknown field or a bad value.
  """
  for item in items:
    field, sep, value = item.partition("=")
    if not sep or not field:
      raise SystemExit(f"{flag} {item!r}: expected FIELD=VALUE (a {type(cfg).__name__} field)")
    try:
      cfg = override(cfg, field, value)
    except ValueError as e:
      raise SystemExit(f"{flag} {item!r}: {e}") from None
  return cfg


class Built:
  """An env, its configs and the loop (or true-reward trainer), sized for ``spec``."""

  def __init__(self, spec: RunSpec, true_reward: bool = False):
    pre = preset(spec.env)
    overrides = dict(pre.env_overrides)
    if spec.env != "point_nav":
      overrides["backend"] = spec.backend
    self.spec = spec
    self.env = make_env(spec.env, **overrides)
    rl = pre.rl if spec.num_envs is None else dataclasses.replace(pre.rl, num_envs=spec.num_envs)
    self.algo_cfg = pre.ppo
    if rl.num_envs % self.algo_cfg.num_minibatches:
      self.algo_cfg = dataclasses.replace(self.algo_cfg,
                                          num_minibatches=math.gcd(rl.num_envs,
                                                                   self.algo_cfg.num_minibatches))
    label_every = pre.loop.label_every
    # Whole evaluation chunks of whole labelling periods: one compiled chunk for the run.
    cycles = max(2 * label_every, int(round(pre.loop.num_cycles * spec.scale)))
    chunk = max(label_every, label_every * round(cycles / spec.eval_points / label_every))
    cycles = chunk * max(1, round(cycles / chunk))
    self.chunk, self.cycles = chunk, cycles
    self.rl = dataclasses.replace(rl, num_iterations=cycles)
    self.steps_per_cycle = self.rl.env_steps_per_iteration * self.env.action_repeat
    self.loop = apply_overrides(dataclasses.replace(
        pre.loop, num_cycles=cycles,
        label_budget=max(1, int(round(pre.loop.label_budget * spec.scale)))), spec.loop, "--loop")
    self.per_round = labels_per_round(self.loop)
    reward = apply_overrides(pre.reward, spec.reward, "--reward")
    model = "ensemble" if spec.scheme == "ensemble" else reward.model
    self.reward = dataclasses.replace(reward, model=model)
    q = dict(scheme=spec.scheme, top_t=int(self.per_round.max()))
    if spec.candidates:
      q["num_candidates"] = spec.candidates
    q.update(spec.query)
    self.query = dataclasses.replace(pre.query, **q)
    self.teacher = apply_overrides(teacher_preset("oracle"), spec.teacher, "--teacher")
    if true_reward:
      self.program = make_trainer(self.env, self.rl, self.algo_cfg)
      self.optimizer = self.program.optimizer
    else:
      self.optimizer = make_optimizer(self.env, self.rl, self.algo_cfg)
      self.program = make_cycle(self.env, self.rl, self.optimizer, self.loop, self.reward,
                                self.query, self.teacher)

  def labels_at_cycle(self, cycles_done: np.ndarray) -> np.ndarray:
    """Labels asked after ``c`` cycles (rounds at cycles 0, n, 2n, ... below c)."""
    cum = np.concatenate([[0], np.cumsum(self.per_round)])
    rounds = np.minimum(-(-np.asarray(cycles_done) // self.loop.label_every), len(self.per_round))
    return cum[rounds]

  def record(self) -> dict:
    out = {"spec": dataclasses.asdict(self.spec), "cycles": self.cycles, "chunk": self.chunk,
           "steps_per_cycle": self.steps_per_cycle, "rl": dataclasses.asdict(self.rl),
           "ppo": dataclasses.asdict(self.algo_cfg), "loop": dataclasses.asdict(self.loop),
           "labels_per_round": self.per_round.tolist()}
    for name in ("reward", "query", "teacher"):
      out[name] = dataclasses.asdict(getattr(self, name))
    return out


def seed_keys(seed: int, seeds: int) -> tuple[jax.Array, jax.Array, jax.Array]:
  """(init, train, eval) keys [S, 2] for seeds seed .. seed + S - 1 (as ``infomax.run``)."""
  keys = jnp.stack([jax.random.PRNGKey(seed + i) for i in range(seeds)])
  return tuple(jnp.stack(k) for k in zip(*[jax.random.split(k, 3) for k in keys]))


def _cycle_keys(k_train: jax.Array, start: int, n: int) -> jax.Array:
  return jax.vmap(lambda kk: jax.vmap(lambda c: jax.random.fold_in(kk, c))(
      start + jnp.arange(n)))(k_train)


_EVALUATORS: dict = {}


def make_evaluator(built: Built, eval_envs: int):
  """``jit(vmap)`` over seeds of the true return of the policy's mode, one episode, [S].

  One per env and size, shared by every scheme's run: the policy networks are the preset's for
  all of them, so the evaluation compiles once per env (an MJX episode is a long compile).
  """
  cache_key = (built.spec.env, built.spec.backend, built.rl.num_envs, eval_envs)
  if cache_key not in _EVALUATORS:
    _EVALUATORS[cache_key] = _evaluator(built, eval_envs)
  return _EVALUATORS[cache_key]


def _evaluator(built: Built, eval_envs: int):
  opt, env = built.optimizer, built.env

  def one(policy, key):
    ev = evaluate(env, lambda o, k: opt.mode(policy, o), key, eval_envs)
    return ev["episode_return"].mean()

  return jax.jit(jax.vmap(one))


def run_curve(built: Built, seed: int, seeds: int, eval_envs: int, label: str = "",
              snapshot=None, partial=None, random_twin: bool = False) -> dict:
  """Runs ``built.program`` for S seeds in chunks and evaluates the policy between chunks.

  With ``random_twin`` the program runs 2S seeds: the S seeds, then the same S seeds (same keys)
  set to ask random pairs in every round (``infomax.as_random_scheme``), the random scheme's
  run paired by seed, in the same compiled program; ``split_twin`` parts the result.

  Args:
    built: the run.
    seed: first seed.
    seeds: S, vmapped in one program.
    eval_envs: fresh environments per evaluation.
    label: prefix of the progress lines.
    snapshot: optional ``snapshot(cycles_done, state)`` called after every chunk (host side).
    partial: optional ``partial(result_so_far)`` called after every chunk but the last (to save
      a run that a time limit may cut short).

  Returns:
    A JSON-able dict: ``cycles`` [C+1] (0, chunk, 2 chunk, ...), ``labels`` [C+1] (asked so far,
    from the schedule), ``env_steps`` [C+1], ``returns`` [S][C+1] (true return of the policy's
    mode, mean over ``eval_envs`` episodes), per-chunk training diagnostics and timings.
  """
  k_init, k_train, k_eval = seed_keys(seed, seeds)
  if random_twin:
    k_init, k_train, k_eval = (jnp.concatenate([k, k]) for k in (k_init, k_train, k_eval))
  t0 = time.perf_counter()
  state = jax.jit(jax.vmap(built.program.init))(k_init)
  if random_twin:
    twin = jnp.arange(2 * seeds) >= seeds
    state = state._replace(random_rounds=jnp.where(
        twin, as_random_scheme(state).random_rounds, state.random_rounds))
  run = jax.jit(built.program.run_seeds)
  ev = make_evaluator(built, eval_envs)
  is_loop = hasattr(state, "queries")
  returns = [np.asarray(ev(state.policy, jax.vmap(lambda k: jax.random.fold_in(k, 0))(k_eval)))]
  cycles, queries = [0], [0]
  per_chunk = {field: [] for field in SEED_AXIS1}  # [C][S] each, from the metrics in CHUNK_METRICS
  if snapshot:
    snapshot(0, state)
  compile_s, done = None, 0
  while done < built.cycles:
    tc = time.perf_counter()
    state, m = run(state, _cycle_keys(k_train, done, built.chunk))
    m = jax.tree.map(np.asarray, m)
    if compile_s is None:
      compile_s = time.perf_counter() - tc
    done += built.chunk
    r = np.asarray(ev(state.policy, jax.vmap(lambda k: jax.random.fold_in(k, done))(k_eval)))
    returns.append(r)
    cycles.append(done)
    for field, metric in CHUNK_METRICS.items():
      if metric in m:
        per_chunk[field].append(np.nanmean(m[metric], axis=1).tolist())
    if is_loop:
      queries.append(int(np.asarray(state.queries).mean()))
    if snapshot:
      snapshot(done, state)
    lab = f" labels {queries[-1]:4d}" if is_loop else ""
    log(f"{label} cycle {done:4d}/{built.cycles}{lab} eval return {r.mean():9.2f} "
        f"(seeds {np.round(r, 1).tolist()}) {time.perf_counter() - t0:6.0f}s")
    if partial and done < built.cycles:
      partial(_result(built, cycles, queries, returns, per_chunk, is_loop, t0, compile_s,
                      complete=False))
  return _result(built, cycles, queries, returns, per_chunk, is_loop, t0, compile_s)


# Per-seed fields of a run's result: ``returns`` is [S][C+1]; the others are [C][S].
SEED_AXIS0 = ("returns",)
# Each [C][S] field -> the compiled cycle's metric it averages over a chunk's cycles, per seed.
# policy_reward_std: the std of the normalised reward PPO got; near 1 while the running moments
# keep up with r_hat, off 1 after a refit moved r_hat. refit_value_loss: the value loss at the
# first step of LoopConfig.critic_refit_epochs' refit, where it is on. A metric the program
# does not report (the loop's own ones under true-reward PPO) leaves its field out.
CHUNK_METRICS = {"train_episode_return": "episode_return",
                 "heldout_accuracy": "heldout_accuracy",
                 "return_correlation": "return_correlation",
                 "policy_reward_std": "policy_reward_std",
                 "reward_scale": "reward_scale",
                 "value_loss": "value_loss",
                 "refit_value_loss": "refit_value_loss",
                 "tie_share": "tie_share",
                 "asked_return_gap": "asked_return_gap"}
SEED_AXIS1 = tuple(CHUNK_METRICS)


def split_twin(result: dict) -> tuple[dict, dict]:
  """A ``run_curve(..., random_twin=True)`` result of 2S seeds as (the scheme's S seeds, the
  random twins' S seeds); the fields that are not per seed go to both."""
  half = len(result["returns"]) // 2
  parts = ({**result}, {**result})
  for part, sl in zip(parts, (slice(0, half), slice(half, None))):
    for key in SEED_AXIS0:
      part[key] = result[key][sl]
    for key in SEED_AXIS1:
      if key in result:
        part[key] = [row[sl] for row in result[key]]
  return parts


def _result(built, cycles, queries, returns, per_chunk, is_loop, t0, compile_s,
            complete=True) -> dict:
  labels = built.labels_at_cycle(np.asarray(cycles))
  if is_loop:
    assert list(labels) == queries, (labels, queries)  # the schedule is exact
  out = {"cycles": cycles, "labels": labels.tolist(),
         "env_steps": (np.asarray(cycles) * built.steps_per_cycle).tolist(),
         "returns": np.stack(returns, 1).tolist(),
         "train_episode_return": per_chunk["train_episode_return"],
         "wall_s": round(time.perf_counter() - t0, 1),
         "first_chunk_s": round(compile_s or 0.0, 1), "complete": complete}
  if is_loop:  # the loop's own fields, those its program reported (CHUNK_METRICS)
    out.update({field: rows for field, rows in per_chunk.items() if rows and field not in out})
  return out


# ---------------------------------------------------------------------------------------------
# Statistics


def t_interval(x: np.ndarray, level: float = 0.95) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """Mean and Student-t interval over seeds (axis 0): mean +- t_{(1+level)/2, S-1} s / sqrt(S)."""
  from scipy import stats

  x = np.asarray(x, np.float64)
  n = x.shape[0]
  mean = x.mean(0)
  if n < 2:
    return mean, mean, mean
  half = stats.t.ppf(0.5 + level / 2, n - 1) * x.std(0, ddof=1) / math.sqrt(n)
  return mean, mean - half, mean + half


def welch_diff(a: np.ndarray, b: np.ndarray, level: float = 0.95):
  """Mean of a - b over seeds (axis 0) with a Welch t interval, per column."""
  from scipy import stats

  a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
  va, vb = a.var(0, ddof=1) / a.shape[0], b.var(0, ddof=1) / b.shape[0]
  se = np.sqrt(va + vb)
  dof = np.where(se > 0, (va + vb) ** 2 / np.maximum(
      va**2 / (a.shape[0] - 1) + vb**2 / (b.shape[0] - 1), 1e-300), 1.0)
  half = stats.t.ppf(0.5 + level / 2, dof) * se
  d = a.mean(0) - b.mean(0)
  return d, d - half, d + half


def paired_diff(a: np.ndarray, b: np.ndarray, level: float = 0.95):
  """Mean of a - b with a paired t interval, per column: row i of ``a`` and of ``b`` are the
  same seed (the same initial policy, environments and, under random rounds, first labels), so
  the interval is that of the per-seed differences, which leaves out what the seeds share (an
  RL run that fails under either scheme)."""
  from scipy import stats

  diff = np.asarray(a, np.float64) - np.asarray(b, np.float64)
  n = diff.shape[0]
  half = stats.t.ppf(0.5 + level / 2, max(n - 1, 1)) * diff.std(0, ddof=1) / np.sqrt(n)
  d = diff.mean(0)
  return d, d - half, d + half


def wilcoxon_p(d: np.ndarray) -> float:
  """Two-sided signed-rank p of differences [S]; nan where every difference is 0."""
  from scipy import stats

  return float(stats.wilcoxon(d).pvalue) if np.any(d != 0) else float("nan")


def same_seeds(a: np.ndarray, b: np.ndarray, seed_a: int, seed_b: int) -> bool:
  """Whether two runs' per-seed results [S, ...] can be paired: the same seeds (first seed
  ``seed_a`` == ``seed_b``, same count) and more than one of them."""
  return a.shape == b.shape and a.shape[0] > 1 and seed_a == seed_b


def tagged_random(name: str, names) -> str | None:
  """The random run of ``names`` with the tag of ``name`` (``SCHEME@TAG``), or with the longest
  ``+``-prefix of the tag that random has (``epig@ens+pow+rr3`` against ``random@ens+pow``, then
  ``random@ens``); None for an untagged name or where random has none of them."""
  _, _, tag = name.partition("@")
  parts = tag.split("+") if tag else []
  for k in range(len(parts), 0, -1):
    if f"random@{'+'.join(parts[:k])}" in names:
      return f"random@{'+'.join(parts[:k])}"
  return None


def twin_name(scheme: str, tag: str | None) -> str:
  """The name of a scheme's random twin (``fig2 --with-random``), the run its goal checks pair it
  with: ``random`` (``random@TAG`` with ``--tag``), or for the ensemble, whose program's reward
  model is the MLP ensemble, ``random@ens`` (``random@ens+TAG``): random queries on that model,
  the name the figures give any random run on it (``--reward model=ensemble --tag ens``)."""
  if scheme == "ensemble":
    return f"random@ens+{tag}" if tag else "random@ens"
  return f"random@{tag}" if tag else "random"


def goal_pairs(runs: dict) -> list[tuple[str, str]]:
  """(information-gain run, its random baseline) pairs of the goal checks.

  Every infogain run (tagged variants included) and plain BALD (on the BNN, as random) against
  plain random; and a tagged infogain or
  BALD run, e.g. ``bald@ens`` (BALD over the ensemble's members, the exact expected information
  gain of that particle posterior), against random with the same tag where there is one, so that
  both use the same reward model. A tag ``MODEL+VARIANT`` (``bald@ens+div``: a query-side
  variant on that model) is compared against ``random@MODEL``, or against the longest prefix of
  the tag that random has (``epig@ens+pow+rr3`` against ``random@ens+pow`` where that exists).
  Plain BALD is compared against ``random@bald`` where there is one: its own random twin (a
  ``--with-random`` BALD program's, renamed on merging beside infogain's twin, ``random``).
  The ensemble (disagreement querying on the MLP ensemble) is compared against ``random@ens``,
  random queries on the same ensemble (its ``--with-random`` twin), where there is one
  (``ensemble@TAG`` against ``random@ens+TAG``).
  """
  pairs = []
  for name in runs:
    base = name.partition("@")[0]
    if base == "ensemble":
      twin = twin_name(base, name.partition("@")[2] or None)
      if twin in runs:
        pairs.append((name, twin))
      continue
    same = "random@bald" if name == "bald" and "random@bald" in runs else tagged_random(name, runs)
    if base in ("infogain", "bald", "epig") and same:
      pairs.append((name, same))
    elif (base in ("infogain", "epig") or name == "bald") and "random" in runs:
      pairs.append((name, "random"))
  return pairs


def labels_to_reach(labels: np.ndarray, curve: np.ndarray, target: float) -> int | None:
  """The first checkpoint's label count at which ``curve`` >= ``target``; None if never."""
  hit = np.nonzero(np.asarray(curve) >= target)[0]
  return int(np.asarray(labels)[hit[0]]) if len(hit) else None


# ---------------------------------------------------------------------------------------------
# point_nav: the reward landscape


def grid_inputs(env, n: int = 61) -> tuple[np.ndarray, jax.Array]:
  """``infomax.envs.point_nav.grid_inputs`` with the coordinates as numpy."""
  g, x = point_nav.grid_inputs(env, n)
  return np.asarray(g), x


def landscape(reward_model, params, x: jax.Array, key: jax.Array,
              num_samples: int = 32) -> tuple[np.ndarray, np.ndarray]:
  """The seed's Figure 3 normalisation: each posterior sample's reward over the grid is scaled to
  mean 0 and std 1 over the grid ("to consolidate the different reward scales"), then the mean
  and std over samples are taken. Returns (mean, std), [n * n] each."""
  r = reward_model.predict(params, x, key,
                           num_samples if reward_model.posterior_samples else None)
  r = (r - r.mean(-1, keepdims=True)) / (r.std(-1, keepdims=True) + 1e-8)
  return np.asarray(r.mean(0)), np.asarray(r.std(0))


def plt():
  """matplotlib's pyplot with the Agg backend, or None where matplotlib is not installed (the
  scripts then write JSON, and ``--replot`` draws the PNGs elsewhere)."""
  try:
    import matplotlib
  except ImportError:
    return None
  matplotlib.use("Agg")
  import matplotlib.pyplot as pyplot

  return pyplot


def snapshots_at_labels(built: Built, seed: int, targets: list[int], label: str = "") -> dict:
  """Runs one seed of the loop a labelling period at a time, until the largest target, and keeps
  the state at the first round boundary where the labels asked reach each target.

  Returns:
    ``{target: (labels_asked, cycles_done, CycleState)}`` (unbatched states).
  """
  k_init, k_train, _ = seed_keys(seed, 1)
  state = jax.jit(jax.vmap(built.program.init))(k_init)
  run = jax.jit(built.program.run_seeds)
  unbatch = lambda s: jax.tree.map(lambda x: x[0], s)
  out, done, t0 = {}, 0, time.perf_counter()
  step = built.loop.label_every
  for target in sorted(targets):
    while int(state.queries[0]) < target and done < built.cycles:
      state, _ = run(state, _cycle_keys(k_train, done, step))
      done += step
    out[target] = (int(state.queries[0]), done, unbatch(state))
    log(f"{label} snapshot for {target} labels: {out[target][0]} labels after {done} cycles, "
        f"{time.perf_counter() - t0:.0f}s")
  return out


def mode_path(built: Built, policy, key: jax.Array) -> np.ndarray:
  """point_nav: positions along one episode of the policy's mode from the start, [T, 2] (the
  start and the first T - 1 moves: after the T-th the episode wrapper has reset the state)."""
  env, opt = built.env, built.optimizer

  @jax.jit
  def path(policy, key):
    s = env.reset(key[None])

    def step(s, _):
      ns = env.step(s, opt.mode(policy, s.obs))
      return ns, ns.obs[0]

    _, obs = jax.lax.scan(step, s, None, length=env.agent_steps_per_episode - 1)
    return jnp.concatenate([s.obs, obs])

  return np.asarray(path(policy, key))


def action_variance_share(reward_model, params, env, n: int = 21, k: int = 5) -> float:
  """point_nav: the share of the posterior-mean reward's variance over an n x n grid of positions
  times a k x k grid of actions in [-1, 1]^2 that the action explains: Var_a(E_o r) / Var(r).
  The true reward depends on the position alone (0)."""
  half = env.unwrapped.box_size / 2
  g, a = np.linspace(-half, half, n), np.linspace(-1.0, 1.0, k)
  xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
  act = np.stack(np.meshgrid(a, a), -1).reshape(-1, 2)
  x = np.concatenate([np.repeat(xy, len(act), 0), np.tile(act, (len(xy), 1))], -1)
  r = np.asarray(reward_model.mean(params, jnp.asarray(x, jnp.float32))).reshape(len(xy), len(act))
  return float(r.mean(0).var() / max(r.var(), 1e-12))


def restore_cli_run(out: str, env: str):
  """The newest checkpoint of a ``python -m infomax.run --env ENV --out OUT`` preference run.

  Rebuilds the run's program from its ``config.json`` (the CLI's own ``_Setup``) and restores
  into the abstract state ``--resume`` uses.

  Returns:
    ``(args, setup, cycle, states)``: the run's argparse namespace, its ``_Setup``, the cycle of
    the checkpoint, and the state with a leading seed axis on every leaf.

  Raises:
    SystemExit: naming the folder, if the run is of another env or on the true reward.
  """
  import argparse

  from infomax import checkpoint, sharding
  from infomax import run as cli

  with open(f"{out}/config.json") as f:
    saved = json.load(f)["args"]
  if saved["env"] != env or saved["true_reward"]:
    raise SystemExit(f"{out}: expected a {env} preference run (got env {saved['env']!r}, "
                     f"true_reward {saved['true_reward']})")
  args = argparse.Namespace(**{**vars(cli.build_parser().parse_args([])), **saved})
  setup = cli._Setup(args)
  abstract = sharding.shard(setup.program, sharding.make_mesh(args.devices, args.seed_devices)) \
      .abstract_state(args.seeds)
  step, states = checkpoint.restore(f"{out}/checkpoints", abstract)
  return args, setup, step, states
