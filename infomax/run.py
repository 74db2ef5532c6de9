"""Command-line entry point: ``python -m infomax.run --env NAME``.

By default this runs the preference-learning loop (the seed's Algorithm 1) with a synthetic
teacher: information-gain queries, a Bayesian reward model, PPO on the learned reward.
``--true-reward`` trains on the environment's own reward instead (the ceiling). Both run as
jitted chunks of cycles, vmapped over ``--seeds``, with a progress bar between chunks.

With ``--out DIR`` the run writes ``config.json``, ``metrics.jsonl`` (appended after every chunk),
orbax checkpoints of the full state (every ``--checkpoint-every`` chunks, atomically),
``summary.json`` and PNG plots. ``--resume DIR`` continues a run from its newest checkpoint with
the configuration it was started with; a killed and resumed run ends bit-identical to an
uninterrupted one (on the same machine). SIGTERM saves a checkpoint after the current chunk, then
exits. A NaN or Inf in the parameters or losses stops the run with a message and leaves the last
good checkpoint as it was. The run is one program sharded over ``--devices`` (default: all;
environments and candidate pairs split over them, ``--seed-devices`` of them along the seeds)
and, with ``--coordinator``, over several processes (``jax.distributed``; see README). This
module is the only place in infomax that does I/O.

``--teacher human`` asks a person instead of a synthetic teacher: every labelling round stops
the compiled cycle (``Cycle.ask``), publishes the chosen pairs as looping clips on a local web
page (the URL with its access token is printed), waits for the answers (``--label-timeout``;
then it saves and stops) and resumes (``Cycle.answer``); the answers are kept in ``OUT/labels``
(SQLite) and a resumed run finds them. Every run with ``--out`` also writes ``policy.gif``, a
short clip of the trained policy.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import signal
import sys
import time

# MuJoCo picks its OpenGL backend when first imported; without a display only EGL or OSMesa can
# render the clips (the policy clip, the labelling page's).
if not os.environ.get("MUJOCO_GL") and not os.environ.get("DISPLAY"):
  os.environ["MUJOCO_GL"] = "egl"

from infomax.config import QUERY_SCHEMES  # noqa: E402
from infomax.envs.registry import BACKENDS, ENV_NAMES  # noqa: E402
from infomax.labelers.synthetic import TEACHERS  # noqa: E402
_SET_SECTIONS = ("env", "rl", "algo", "loop", "reward", "query", "teacher")

_SAVED_ARGS = ("env", "algo", "true_reward", "query", "teacher", "labels", "label_every",
               "schedule", "policy_reward", "segment_length", "candidates", "cycles", "steps", "num_envs", "unroll_length",
               "episode_length", "backend", "seed", "seeds", "chunk", "eval_envs",
               "checkpoint_every", "set")


class _OneLineParser(argparse.ArgumentParser):
  """An ArgumentParser whose errors are one line naming the option and the valid values."""

  def error(self, message: str):
    self.exit(2, f"{self.prog}: error: {message}\n")


def _positive_int(text: str) -> int:
  try:
    value = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"{text!r} is not an integer (expected an integer >= 1)")
  if value < 1:
    raise argparse.ArgumentTypeError(f"{value} is invalid (expected an integer >= 1)")
  return value


def build_parser() -> argparse.ArgumentParser:
  p = _OneLineParser(
      prog="python -m infomax.run",
      description="Train an agent from synthetic pairwise preferences (the seed's Algorithm 1), "
                  "or with --true-reward on the environment's own reward.")
  a = p.add_argument
  a("--env", default="point_nav", choices=ENV_NAMES, help="environment (default: %(default)s)")
  a("--algo", default="ppo", choices=("ppo", "trpo"), help="policy optimiser (default: %(default)s)")
  a("--true-reward", action="store_true",
    help="optimise the environment's true reward (the ceiling) instead of learned preferences")
  a("--query", default="infogain", choices=QUERY_SCHEMES,
    help="query scheme: infogain (expected one-step KL), bald (mutual information), random, "
         "ensemble (disagreement of an MLP ensemble) (default: %(default)s)")
  a("--teacher", default="oracle", choices=(*TEACHERS, "human"),
    help="synthetic teacher, B-Pref's named ones, or human: you, on a local web page "
         "(needs --out) (default: %(default)s)")
  a("--labels", type=_positive_int, default=None,
    help="label budget: queries sent to the teacher in the run (default: the env preset's)")
  a("--label-every", type=_positive_int, default=None,
    help="a labelling round every N cycles (default: the env preset's)")
  a("--schedule", default=None, choices=("constant", "anneal"),
    help="labels per round: constant, or anneal as Christiano et al. (default: the preset's)")
  a("--policy-reward", default=None, choices=("mean", "sample", "lcb"),
    help="reward handed to the policy: posterior mean, one posterior sample per update, or "
         "the mean minus reward.pessimism posterior std (default: the preset's)")
  a("--segment-length", type=_positive_int, default=None,
    help="steps per query segment, at most --unroll-length (default: the env preset's)")
  a("--candidates", type=_positive_int, default=None,
    help="segments cut from each labelling round's rollout; all their pairs are scored "
         "(default: the env preset's)")
  a("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
    help="override any preset setting, repeatable: SECTION is one of "
         f"{', '.join(_SET_SECTIONS)}; FIELD a field of that config (dotted for nested ones, "
         "e.g. algo.network.min_std=0.1, reward.kl_weight=0.1, env.episode_length=200); "
         "applied after the other options; config.json records the result")
  a("--cycles", type=_positive_int, default=None,
    help="cycles (rollout + policy update) to run (default: the env preset's)")
  a("--steps", type=_positive_int, default=None,
    help="env steps to run instead of --cycles (rounded up to whole cycles)")
  a("--num-envs", type=_positive_int, default=None, help="parallel environments (default: preset)")
  a("--unroll-length", type=_positive_int, default=None,
    help="steps per environment per rollout (default: preset)")
  a("--episode-length", type=_positive_int, default=None,
    help="episode time limit in env steps (default: preset)")
  a("--backend", default="mjx", choices=BACKENDS,
    help="Brax physics backend of the MuJoCo tasks (default: %(default)s)")
  a("--seed", type=int, default=0, help="first PRNG seed (default: %(default)s)")
  a("--seeds", type=_positive_int, default=1,
    help="independent seeds seed, seed+1, ... vmapped in one program (default: %(default)s)")
  a("--chunk", type=_positive_int, default=None,
    help="cycles per compiled chunk between progress reports (default: about 20 per run)")
  a("--eval-envs", type=_positive_int, default=64,
    help="environments in the final evaluation (default: %(default)s)")
  a("--out", default=None, help="folder for config, metrics, checkpoints, summary and plots")
  a("--checkpoint-every", type=_positive_int, default=1,
    help="save a checkpoint every N chunks when --out is set (default: %(default)s)")
  a("--resume", default=None, metavar="DIR",
    help="continue the run in DIR from its newest checkpoint, with its saved configuration")
  a("--no-progress", action="store_true", help="no progress bar")
  h = p.add_argument_group("labelling by hand (--teacher human; not saved)")
  h.add_argument("--label-timeout", type=float, default=3600.0, metavar="SECONDS",
                 help="longest wait for a round's answers; then the run saves and stops "
                      "(default: %(default)s)")
  h.add_argument("--label-host", default="127.0.0.1",
                 help="address the labelling page listens on (default: %(default)s)")
  h.add_argument("--label-port", type=int, default=8765,
                 help="its TCP port; 0 picks a free one (default: %(default)s)")
  d = p.add_argument_group("devices and hosts (not saved: a run may resume on other devices)")
  d.add_argument("--devices", type=_positive_int, default=None,
                 help="devices to shard the run over: environments, candidate pairs and seeds "
                      "(default: all, of every process)")
  d.add_argument("--seed-devices", type=_positive_int, default=1,
                 help="of those, devices along the seeds axis; --seeds must be a multiple "
                      "(default: %(default)s, environments over all devices)")
  d.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                 help="multi-host: process 0's address, for jax.distributed.initialize; 'auto' "
                      "detects it on SLURM, Open MPI or TPU (default: one process)")
  d.add_argument("--num-processes", type=_positive_int, default=None,
                 help="multi-host: number of processes (default: detected)")
  d.add_argument("--process-id", type=int, default=None,
                 help="multi-host: this process's index, 0 .. N-1 (default: detected)")
  return p


def _fail(message: str) -> int:
  print(f"python -m infomax.run: error: {message}", file=sys.stderr)
  return 2


def _parse_sets(items, true_reward: bool) -> dict[str, list[tuple[str, str]]]:
  """``--set SECTION.FIELD=VALUE`` items grouped by section.

  Raises:
    ValueError: for an item without ``=`` or a section, an unknown section, or a preference-loop
      section with ``--true-reward``.
  """
  out = {name: [] for name in _SET_SECTIONS}
  for item in items:
    path, eq, text = item.partition("=")
    section, dot, field = path.strip().partition(".")
    if not eq or not dot or not field:
      raise ValueError(f"--set {item!r}: expected SECTION.FIELD=VALUE, e.g. reward.kl_weight=0.1")
    if section not in out:
      raise ValueError(f"--set {item!r}: unknown section {section!r}; valid: "
                       f"{', '.join(_SET_SECTIONS)}")
    if true_reward and section in ("loop", "reward", "query", "teacher"):
      raise ValueError(f"--set {item!r}: section {section!r} configures the preference loop, "
                       f"which --true-reward does not run; valid there: env, rl, algo")
    out[section].append((field, text))
  return out


def _apply(cfg, items, section: str):
  """``cfg`` with each ``(field, text)`` of ``--set`` applied (``config.override``)."""
  from infomax.config import override

  for field, text in items:
    try:
      cfg = override(cfg, field, text)
    except ValueError as e:
      raise ValueError(f"--set {section}.{field}={text}: {e}") from None
  return cfg


_WORDS = {"true": True, "false": False, "none": None}


def _literal(text: str):
  """An env override's value: a Python literal where it reads as one (``true`` / ``false`` /
  ``none`` in any case too, as the other sections read them), else the string."""
  from infomax.config import parse_literal

  word = text.strip().lower()
  if word in _WORDS:
    return _WORDS[word]
  try:
    return parse_literal(text)
  except ValueError:
    return text


def _batch_rule(query) -> str:
  """One line for the log: how each labelling round picks its pairs."""
  if query.scheme == "random":
    return "random pairs every round"
  rule = ("the top t by score" if query.power_beta is None
          else f"drawn with probability proportional to score^{query.power_beta:g} (power batches)")
  if query.joint_batch:
    rule += ", each pick's score given the earlier picks (joint batch)"
  first = (f"random pairs in the first {query.random_rounds} round(s), then "
           if query.random_rounds else "")
  if query.random_share:
    rounds = ("" if query.random_share_rounds is None
              else f" in its first {query.random_share_rounds} round(s)")
    rule += f", a share {query.random_share:g} of each batch random{rounds}"
  return f"{first}{query.scheme}, {rule}"


class _Setup:
  """Everything built from the arguments: env, configs and the program (Cycle or Trainer)."""

  def __init__(self, args):
    from infomax.labelers import TeacherConfig, teacher_preset
    from infomax.loop import labels_per_round, make_cycle
    from infomax.presets import preset
    from infomax.envs import make_env
    from infomax.rl import make_optimizer, make_trainer

    pre = preset(args.env)
    sets = _parse_sets(args.set, args.true_reward)
    env_overrides = dict(pre.env_overrides)
    if args.episode_length:
      env_overrides["episode_length"] = args.episode_length
    if args.env != "point_nav":
      env_overrides["backend"] = args.backend
    for field, text in sets["env"]:
      env_overrides[field] = _literal(text)
    self.env = make_env(args.env, **env_overrides)
    import jax

    # On a GPU or TPU the preset's accelerator sizes replace its CPU sizes, unless --num-envs is
    # given (then the CPU cycle count goes with it).
    accel = jax.default_backend() != "cpu" and not args.num_envs
    default_envs, default_cycles = pre.default_sizes(accel)
    self.sizes = "accelerator" if (default_envs, default_cycles) != pre.default_sizes(False) \
        else "cpu"
    rl = dataclasses.replace(pre.rl, algo=args.algo, num_envs=args.num_envs or default_envs,
                             unroll_length=args.unroll_length or pre.rl.unroll_length)
    cycles = args.cycles or default_cycles
    rl = _apply(dataclasses.replace(rl, num_iterations=cycles), sets["rl"], "rl")
    steps_per_cycle = rl.env_steps_per_iteration * self.env.action_repeat
    if args.steps:
      cycles = -(-args.steps // steps_per_cycle)
      rl = dataclasses.replace(rl, num_iterations=cycles)
    cycles = rl.num_iterations
    self.rl = rl
    self.algo_cfg = _apply(pre.algo_config(args.algo), sets["algo"], "algo")
    self.steps_per_cycle = steps_per_cycle
    self.env_overrides = env_overrides
    self.loop = self.reward = self.query = self.teacher = None
    if args.true_reward:
      self.program = make_trainer(self.env, self.rl, self.algo_cfg)
      self.optimizer = self.program.optimizer
      return
    self.loop = _apply(dataclasses.replace(
        pre.loop, num_cycles=cycles, label_budget=args.labels or pre.loop.label_budget,
        label_every=args.label_every or pre.loop.label_every,
        schedule=args.schedule or pre.loop.schedule), sets["loop"], "loop")
    model = "ensemble" if args.query == "ensemble" else pre.reward.model
    self.reward = _apply(dataclasses.replace(
        pre.reward, model=model, policy_reward=args.policy_reward or pre.reward.policy_reward),
        sets["reward"], "reward")
    top_t = int(labels_per_round(self.loop).max())
    self.query = _apply(dataclasses.replace(
        pre.query, scheme=args.query, top_t=top_t,
        segment_length=args.segment_length or pre.query.segment_length,
        num_candidates=args.candidates or pre.query.num_candidates), sets["query"], "query")
    # A human answers on the host (Cycle.ask / answer); the compiled synthetic teacher is unused.
    self.teacher = None if args.teacher == "human" else _apply(teacher_preset(args.teacher),
                                                                sets["teacher"], "teacher")
    self.optimizer = make_optimizer(self.env, self.rl, self.algo_cfg)
    self.program = make_cycle(self.env, self.rl, self.optimizer, self.loop, self.reward,
                              self.query, self.teacher or TeacherConfig())

  def record(self, args) -> dict:
    import jax

    out = {"args": {k: getattr(args, k) for k in _SAVED_ARGS}, "env_overrides": self.env_overrides,
           "rl": dataclasses.asdict(self.rl), "algo_config": dataclasses.asdict(self.algo_cfg),
           "device": str(jax.devices()[0]), "jax": jax.__version__}
    for name in ("loop", "reward", "query", "teacher"):
      cfg = getattr(self, name)
      if cfg is not None:
        out[name] = dataclasses.asdict(cfg)
    return out


def _finite(tree) -> bool:
  import jax
  import numpy as np

  from infomax.sharding import to_host

  leaves = jax.tree.leaves(to_host(tree))
  return all(np.isfinite(x).all() for x in leaves if np.issubdtype(x.dtype, np.floating))


def _jsonable(v):
  return None if isinstance(v, float) and not math.isfinite(v) else v


def _plot_returns(path, rows, xkey, xlabel, title):
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  import numpy as np

  by_x: dict[float, list[float]] = {}
  for r in rows:
    if r.get("episode_return") is not None and math.isfinite(r["episode_return"]):
      by_x.setdefault(r[xkey], []).append(r["episode_return"])
  fig, ax = plt.subplots(figsize=(6, 4))
  if by_x:
    xs = sorted(by_x)
    mean = np.array([np.mean(by_x[x]) for x in xs])
    lo = np.array([np.min(by_x[x]) for x in xs])
    hi = np.array([np.max(by_x[x]) for x in xs])
    ax.plot(xs, mean, marker="o", ms=2, label="mean over seeds")
    if any(len(v) > 1 for v in by_x.values()):
      ax.fill_between(xs, lo, hi, alpha=0.25, label="min-max over seeds")
      ax.legend()
  ax.set_xlabel(xlabel)
  ax.set_ylabel("true episode return (training episodes)")
  ax.set_title(title)
  ax.grid(alpha=0.3)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)


def _plot_landscape(path, setup, reward_params, goal, key):
  """The seed's Figure 3: mean and std of the normalised learned reward over posterior samples."""
  import jax
  import jax.numpy as jnp
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  from infomax.envs.point_nav import grid_inputs

  half = setup.env.unwrapped.box_size / 2
  _, x = grid_inputs(setup.env, 61)
  model = setup.program.reward_model
  r = model.predict(reward_params, x, key, 32 if model.posterior_samples else None)
  r = (r - r.mean(-1, keepdims=True)) / (r.std(-1, keepdims=True) + 1e-8)  # per sample
  mean, std = r.mean(0).reshape(61, 61), r.std(0).reshape(61, 61)
  fig, axes = plt.subplots(1, 2, figsize=(9, 4))
  for ax, img, name in ((axes[0], mean, "mean"), (axes[1], std, "std")):
    im = ax.imshow(img, origin="lower", extent=(-half, half, -half, half), cmap="viridis")
    ax.plot(*goal, marker="*", color="red", ms=12)
    ax.set_title(f"learned reward {name} (normalised)")
    fig.colorbar(im, ax=ax, fraction=0.046)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)


class _HumanLabels:
  """``--teacher human``: the queue in ``OUT/labels``, the page served from a thread, the teacher.

  Raises:
    OSError: if the page's address cannot be bound.
    RuntimeError: if the environment's clips cannot be rendered.
  """

  def __init__(self, args, setup, out_dir: str):
    from infomax.label_server import LabelStore, load_or_create_token, make_app, page_url, start
    from infomax.label_server.render import make_clip_renderer
    from infomax.labelers.human import HumanTeacher

    self.store = LabelStore(os.path.join(out_dir, "labels"))
    self.store.set_meta("title", f"infomax: {args.env}, which clip is better?")
    token = load_or_create_token(self.store.directory)
    self.renderer = make_clip_renderer(setup.env)
    self.teacher = HumanTeacher(self.store, self.renderer, args.label_timeout)
    self.server = start(make_app(self.store, token), args.label_host, args.label_port)
    self.url = page_url(self.server.host, self.server.port, token)
    self.label_every = setup.loop.label_every

  def round(self, program, state, keys, cycle: int, should_stop):
    """One labelling cycle (``keys`` [S]): ask, publish, wait, answer. None if stopped."""
    import jax

    from infomax import sharding

    mid, request = program.ask_seeds(state, keys)
    answers = self.teacher.answers(cycle // self.label_every, sharding.to_host(request),
                                   should_stop)
    if answers is None:
      return None
    new_state, m = program.answer_seeds(mid, request, answers, keys)
    return new_state, jax.tree.map(lambda x: x[:, None], m)  # [S] -> [S, 1 cycle]

  def close(self):
    self.server.stop()
    self.renderer.close()


def _write_policy_clip(path: str, setup, ev, max_frames: int = 100) -> None:
  """A clip of seed 0's policy in its evaluation episode (at most ``max_frames`` frames, evenly
  spaced over the episode)."""
  import numpy as np

  from infomax.label_server.render import make_clip_renderer

  alive = np.flatnonzero(ev["alive"][0] > 0)
  qpos = ev["qpos"][0][: alive[-1] + 1 if alive.size else 1]
  qpos = qpos[np.unique(np.linspace(0, len(qpos) - 1, min(len(qpos), max_frames)).round()
                        .astype(int))]
  renderer = make_clip_renderer(setup.env)
  try:
    clip = renderer.clip(qpos)
  finally:
    renderer.close()
  with open(path, "wb") as f:
    f.write(clip)


def main(argv=None) -> int:
  parser = build_parser()
  args = parser.parse_args(argv)
  out_dir = args.out
  if args.resume:
    cfg_path = os.path.join(args.resume, "config.json")
    if not os.path.isfile(cfg_path):
      return _fail(f"--resume {args.resume!r}: no config.json there (expected a folder written "
                   f"by --out)")
    with open(cfg_path) as f:
      saved = json.load(f)["args"]
    no_progress = args.no_progress
    args = argparse.Namespace(**{**vars(args), **saved})
    args.no_progress = no_progress
    out_dir = args.resume

  if args.coordinator or args.num_processes or args.process_id is not None:
    import jax  # Before anything touches a jax backend.

    address = None if args.coordinator in (None, "auto") else args.coordinator
    jax.distributed.initialize(address, args.num_processes, args.process_id)

  human = args.teacher == "human" and not args.true_reward
  if human and not out_dir:
    return _fail("--teacher human needs --out DIR (the labels are kept in DIR/labels)")
  if human and (args.coordinator or args.num_processes):
    return _fail("--teacher human runs in one process; drop --coordinator / --num-processes")
  if human and not args.label_timeout > 0:
    return _fail(f"--label-timeout {args.label_timeout} is invalid (expected seconds > 0)")

  try:
    setup = _Setup(args)
  except ValueError as e:
    return _fail(str(e))

  import jax
  import jax.numpy as jnp
  import numpy as np
  from tqdm import tqdm

  from infomax import checkpoint, sharding
  from infomax.rl import evaluate

  program, rl = setup.program, setup.rl
  try:
    mesh = sharding.make_mesh(args.devices, args.seed_devices)
    sharded = sharding.shard(program, mesh)
    if args.seeds % args.seed_devices:
      raise sharding.divisibility_error("seeds", args.seeds, args.seed_devices, sharding.SEEDS)
  except ValueError as e:
    return _fail(str(e))
  # Several processes run the same program; process 0 alone writes files and reports.
  main_process = jax.process_index() == 0
  if main_process:
    print(f"mesh: {sharding.describe(mesh)}", flush=True)
    print(f"sizes: {rl.num_envs} envs, {rl.num_iterations} cycles of "
          f"{setup.steps_per_cycle:,} env steps ({setup.sizes} defaults of the {args.env} preset "
          f"unless set on the command line)", flush=True)
    if setup.query is not None:
      print(f"queries: {_batch_rule(setup.query)}", flush=True)
  total = rl.num_iterations
  chunk = args.chunk or max(1, total // 20)
  keys = jnp.stack([jax.random.PRNGKey(args.seed + i) for i in range(args.seeds)])
  k_init, k_train, k_eval = (jnp.stack(k) for k in zip(*[jax.random.split(k, 3) for k in keys]))
  vinit, vrun = sharded.init_seeds, sharded.run_seeds
  cycle_keys = jax.jit(lambda k, start, n: jax.vmap(
      lambda kk: jax.vmap(lambda c: jax.random.fold_in(kk, c))(start + jnp.arange(n)))(k),
      static_argnums=2)

  done = 0
  ckpt_dir = os.path.join(out_dir, "checkpoints") if out_dir else None
  if args.resume:
    abstract = sharded.abstract_state(args.seeds)
    try:
      done, state = checkpoint.restore(ckpt_dir, abstract)
    except (FileNotFoundError, ValueError) as e:
      return _fail(f"--resume: {e}")
  else:
    state = vinit(k_init)
  if out_dir:
    os.makedirs(out_dir, exist_ok=True)
    if not args.resume and main_process:
      with open(os.path.join(out_dir, "config.json"), "w") as f:
        json.dump({**setup.record(args), "mesh": sharding.describe(mesh)}, f, indent=1,
                  default=str)
  metrics_path = os.path.join(out_dir, "metrics.jsonl") if out_dir else None
  rows = []
  if metrics_path and args.resume and main_process and os.path.exists(metrics_path):
    # Keep only the cycles the checkpoint covers: later ones are recomputed identically.
    with open(metrics_path) as f:
      rows = [r for r in map(json.loads, f) if r["cycle"] <= done]
    with open(metrics_path, "w") as f:
      f.writelines(json.dumps(r) + "\n" for r in rows)
  metrics_file = open(metrics_path, "a") if metrics_path and main_process else None

  labels = None
  if human:
    try:
      labels = _HumanLabels(args, setup, out_dir)
    except (OSError, RuntimeError) as e:
      return _fail(f"--teacher human: {e}")
    answered, requested = labels.store.progress()
    print(f"labelling page ({answered} / {requested} answered so far); open:\n  {labels.url}",
          flush=True)

  stop = {"signal": None}
  previous = signal.signal(signal.SIGTERM, lambda signum, frame: stop.update(signal=signum))
  mode = "true reward" if args.true_reward else f"{args.query}/{args.teacher}"
  bar = tqdm(total=total, initial=done, unit="cycle", dynamic_ncols=True,
             disable=args.no_progress or not main_process, desc=f"{args.env} {mode}")
  t_start = time.perf_counter()
  chunks_since_save = 0
  try:
    while done < total:
      n = min(chunk, total - done)
      at_round = labels is not None and done % setup.loop.label_every == 0
      if labels is not None:  # Chunks end before each labelling cycle, which runs alone.
        n = 1 if at_round else min(n, -done % setup.loop.label_every)
      try:
        if at_round:
          bar.write(f"labelling round {done // setup.loop.label_every}: waiting for answers at "
                    f"{labels.url}")
          result = labels.round(sharded, state, cycle_keys(k_train, done, 1)[:, 0], done,
                                lambda: stop["signal"] is not None)
          if result is None:  # SIGTERM while waiting: the round is asked again on resume.
            bar.close()
            checkpoint.save(ckpt_dir, done, state)
            print(f"python -m infomax.run: received SIGTERM: saved cycle {done} to {ckpt_dir}; "
                  f"answered labels are kept in {labels.store.path}; resume with --resume "
                  f"{out_dir}", file=sys.stderr)
            return 143
          new_state, m = result
        else:
          new_state, m = vrun(state, cycle_keys(k_train, done, n))
      except ValueError as e:  # Raised while tracing: sizes the mesh cannot split.
        bar.close()
        return _fail(str(e))
      except TimeoutError as e:  # The human teacher's LabelTimeout.
        bar.close()
        checkpoint.save(ckpt_dir, done, state)
        print(f"python -m infomax.run: error: {e} (--label-timeout {args.label_timeout:g}); "
              f"saved cycle {done} to {ckpt_dir} and the answers so far in "
              f"{labels.store.path}; answer the rest with python -m infomax.label_server "
              f"--queue {labels.store.directory} or continue with --resume {out_dir}",
              file=sys.stderr)
        return 1
      m = jax.tree.map(np.asarray, m)
      bad = [k for k in ("value_loss", "policy_loss") if k in m and not np.isfinite(m[k]).all()]
      if bad or not _finite((new_state.policy.params, getattr(new_state, "reward", None))):
        bar.close()
        what = ", ".join(bad) if bad else "parameters"
        where = f"; the last good checkpoint (cycle {checkpoint.latest_step(ckpt_dir)}) is kept " \
                f"in {ckpt_dir}" if ckpt_dir else ""
        print(f"python -m infomax.run: error: non-finite {what} in cycles {done + 1}-{done + n}"
              f"{where}", file=sys.stderr)
        return 1
      state = new_state
      for i in range(n):
        for s in range(args.seeds):
          row = {"cycle": done + i + 1, "seed": args.seed + s,
                 "env_steps": (done + i + 1) * setup.steps_per_cycle,
                 "wall_s": round(time.perf_counter() - t_start, 3)}
          row.update({k: _jsonable(float(v[s, i])) for k, v in m.items()})
          rows.append(row)
          if metrics_file:
            metrics_file.write(json.dumps(row) + "\n")
      if metrics_file:
        metrics_file.flush()
      done += n
      chunks_since_save += 1
      if ckpt_dir and (chunks_since_save >= args.checkpoint_every or done == total
                       or stop["signal"]):
        checkpoint.save(ckpt_dir, done, state)
        chunks_since_save = 0
      recent = [r for r in rows[-n * args.seeds:] if r.get("episode_return") is not None]
      post = {"steps": f"{done * setup.steps_per_cycle:.3g}"}
      if recent:
        post["ret"] = f"{np.mean([r['episode_return'] for r in recent]):.1f}"
      if not args.true_reward:
        last = rows[-1]
        post["labels"] = int(last["queries"])
        accs = [r["heldout_accuracy"] for r in rows if r.get("heldout_accuracy") is not None]
        if accs:
          post["acc"] = f"{accs[-1]:.2f}"
      bar.set_postfix(post)
      bar.update(n)
      if stop["signal"]:
        bar.close()
        saved = f"saved cycle {done} to {ckpt_dir}; resume with --resume {out_dir}" if ckpt_dir \
            else "no --out, nothing saved"
        print(f"python -m infomax.run: received SIGTERM: {saved}", file=sys.stderr)
        return 143
  finally:
    signal.signal(signal.SIGTERM, previous)
    if metrics_file:
      metrics_file.close()
    if labels is not None:
      labels.close()
  bar.close()
  wall = time.perf_counter() - t_start
  state = sharding.to_host(state)  # The whole state in every process (a collective).
  if not main_process:
    return 0

  opt = setup.optimizer
  ev = jax.jit(jax.vmap(lambda s, k: evaluate(setup.env, lambda o, kk: opt.mode(s.policy, o), k,
                                              args.eval_envs, record_qpos=True)))(state, k_eval)
  ev = jax.tree.map(np.asarray, ev)
  summary = {"env": args.env, "mode": mode, "algo": args.algo, "seeds": args.seeds,
             "cycles": total, "env_steps": total * setup.steps_per_cycle,
             "wall_s": round(wall, 1),
             "device": jax.devices()[0].device_kind, "jax": jax.__version__,
             "python": platform.python_version(),
             "eval_return_mean": float(ev["episode_return"].mean()),
             "eval_return_per_seed": [round(float(x), 3) for x in ev["episode_return"].mean(1)]}
  if setup.loop is not None and setup.loop.explore_fraction > 0:
    # The exploration branch's env steps (LoopConfig.explore_fraction), beside the policy's.
    loop = setup.loop
    summary["explore_env_steps"] = (loop.num_rounds * loop.explore_envs(setup.rl.num_envs) *
                                    (setup.rl.unroll_length + loop.explore_lead) *
                                    setup.env.action_repeat)
  summary.update({f"eval_{k}_mean": float(v.mean()) for k, v in ev.items() if k.startswith("final_")})
  if not args.true_reward:
    last = {s: [r for r in rows if r["seed"] == args.seed + s] for s in range(args.seeds)}
    summary["queries"] = int(np.asarray(state.queries).mean())
    summary["labels_kept"] = int(np.asarray(state.labels.count).mean())
    summary["skipped"] = int(np.asarray(state.skipped).mean())
    accs = [r["heldout_accuracy"] for s in last for r in last[s][-setup.loop.label_every * 3:]
            if r.get("heldout_accuracy") is not None]
    corrs = [r["return_correlation"] for s in last for r in last[s][-setup.loop.label_every * 3:]
             if r.get("return_correlation") is not None]
    if accs:
      summary["heldout_accuracy_last_rounds"] = float(np.mean(accs))
    if corrs:
      summary["return_correlation_last_rounds"] = float(np.mean(corrs))
    if setup.loop.explore_fraction > 0:
      # How often the scheme's labelled segments came from the exploration branch, against the
      # candidates' share (what uniformly random pairs give on average), over every round.
      for k in ("explore_share", "explore_candidates"):
        vals = [r[k] for r in rows if r.get(k) is not None]
        if vals:
          summary[f"{k}_mean"] = float(np.mean(vals))
  print()
  width = max(len(k) for k in summary)
  for k, v in summary.items():
    print(f"  {k:<{width}}  {v:.4g}" if isinstance(v, float) else f"  {k:<{width}}  {v}")
  if out_dir:
    with open(os.path.join(out_dir, "summary.json"), "w") as f:
      json.dump(summary, f, indent=1)
    if args.true_reward:
      _plot_returns(os.path.join(out_dir, "return.png"), rows, "env_steps", "env steps",
                    f"{args.env}: true reward")
    else:
      _plot_returns(os.path.join(out_dir, "return.png"), rows, "queries", "labels used",
                    f"{args.env}: {mode}")
      if args.env == "point_nav":
        first = jax.tree.map(lambda x: x[0], state.reward.params)
        _plot_landscape(os.path.join(out_dir, "reward_landscape.png"), setup, first,
                        setup.env.unwrapped.goal, k_eval[0])
    try:
      _write_policy_clip(os.path.join(out_dir, "policy.gif"), setup, ev)
    except Exception as e:  # A missing OpenGL must not cost the run its results.
      print(f"python -m infomax.run: warning: no policy clip ({type(e).__name__}: {e})",
            file=sys.stderr)
    print(f"  wrote {out_dir}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
