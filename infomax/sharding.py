"""The cycle on several devices and hosts: batch axes sharded over a mesh, parameters replicated.

One SPMD program (``jax.jit`` with ``NamedSharding`` in/out shardings; no ``pmap``) on a mesh of
two named axes, ``("seeds", "batch")``:

* ``batch`` shards the environments (every leaf of the batched env state, the rollout
  ``Transition[T, B]``, each PPO / TRPO minibatch) and the candidate pairs a query scheme scores;
* ``seeds`` shards ``run_seeds``'s leading axis (independent seeds);
* everything else (policy and reward parameters, optimiser states, normalisers, the label
  buffer, counters) is replicated.

Losses are means over the batch, so under jit's SPMD partitioning every device computes the
gradient of its share and XLA inserts the all-reduce: the program is the one-device program, and
results equal it up to floating-point reduction order. Inside the cycle, ``constrain`` pins the
batch axis of the env state, the rollout and the minibatches (``rollout.collect``,
``policy.ppo.shuffled_minibatches``), and ``query._batching.map_pairs`` pads the pair chunks to
a multiple of the ``batch`` devices and shards them. These annotations read the mesh that
``shard`` installs while tracing (``jax.sharding.use_abstract_mesh``) and are no-ops without one,
so ``jax.jit(cycle.run)`` is the plain one-device program.

Multi-host: call ``jax.distributed.initialize`` first (the CLI's ``--coordinator``); the mesh
then spans every process's devices, each process runs the same program on the same inputs, and
``checkpoint.save`` / ``restore`` write and read the global arrays (orbax, one shard per
process).

Usage::

    mesh = make_mesh()                          # all devices on the batch axis
    prog = shard(cycle, mesh)                   # or a true-reward rl.Trainer
    states = prog.init_seeds(jax.random.split(key, S))
    states, metrics = prog.run_seeds(states, keys)   # keys [S, K]
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

SEEDS = "seeds"
BATCH = "batch"


def _multiples(value: int, n: int) -> str:
  lo, hi = value // n * n, -(-value // n) * n
  return f"{lo} or {hi}" if lo else f"{hi}"


def divisibility_error(name: str, value: int, devices: int, axis: str = BATCH,
                       allowed: str | None = None) -> ValueError:
  """The error for a size ``value`` that the ``devices`` of mesh axis ``axis`` cannot split.

  ``allowed`` replaces the default advice (a multiple of ``devices``, e.g. the nearest two).
  """
  allowed = allowed or f"a multiple of {devices}, e.g. {_multiples(value, devices)}"
  return ValueError(f"{name}={value} is invalid on {devices} devices (the mesh's {axis!r} axis "
                    f"shards it); allowed: {allowed}, or fewer devices")


def make_mesh(num_devices: int | None = None, seed_devices: int = 1) -> Mesh:
  """A ``("seeds", "batch")`` mesh of ``seed_devices x num_devices / seed_devices`` devices.

  Args:
    num_devices: devices in the mesh, the first of ``jax.devices()`` (default: all, of every
      process). With several processes the mesh must hold all of them.
    seed_devices: devices along the ``seeds`` axis; the rest of the factor goes to ``batch``
      (1, the default: environments and pairs over every device, seeds vmapped on each).

  Raises:
    ValueError: if ``num_devices`` is not in [1, available], is not all devices with several
      processes, or is not a multiple of ``seed_devices``.
  """
  available = jax.device_count()
  n = available if num_devices is None else int(num_devices)
  if not 1 <= n <= available:
    raise ValueError(f"devices={n} is invalid; allowed: 1 <= value <= {available} (the devices "
                     f"{jax.process_count()} process(es) can see)")
  if jax.process_count() > 1 and n != available:
    raise ValueError(f"devices={n} is invalid with {jax.process_count()} processes; allowed: "
                     f"{available} (a mesh must hold every process's devices)")
  if seed_devices < 1 or n % seed_devices:
    raise ValueError(f"seed_devices={seed_devices} is invalid for {n} devices; allowed: a "
                     f"divisor of {n}")
  return jax.make_mesh((seed_devices, n // seed_devices), (SEEDS, BATCH),
                       axis_types=(jax.sharding.AxisType.Auto,) * 2,
                       devices=jax.devices()[:n])


def describe(mesh: Mesh) -> str:
  """One line naming the mesh, e.g. ``seeds 1 x batch 4 = 4 cpu device(s), 1 process(es)``."""
  kinds = sorted({d.platform for d in mesh.devices.flat})
  procs = len({d.process_index for d in mesh.devices.flat})
  return (f"seeds {mesh.shape[SEEDS]} x batch {mesh.shape[BATCH]} = {mesh.devices.size} "
          f"{'/'.join(kinds)} device(s), {procs} process(es)")


def _batch_devices_in_context() -> int | None:
  mesh = jax.sharding.get_abstract_mesh()
  if mesh.empty or BATCH not in mesh.axis_names:
    return None
  return mesh.shape[BATCH]


def batch_devices() -> int:
  """Devices on the ``batch`` axis of the mesh being traced under (1 without a mesh)."""
  return _batch_devices_in_context() or 1


def constrain(tree: Any, axis: int, name: str, allowed: str | None = None) -> Any:
  """Shards dimension ``axis`` of every leaf of ``tree`` over the ``batch`` mesh axis.

  Called while tracing; without a mesh (plain ``jax.jit``) or with one ``batch`` device it
  returns ``tree`` unchanged. Leaves of rank <= ``axis`` are left to the partitioner.

  Args:
    tree: arrays whose dimension ``axis`` is a batch of environments or pairs.
    axis: the batch dimension, static.
    name: what that dimension counts, for the error message.
    allowed: the error's advice, formatted with ``n``, the batch devices (default: a multiple
      of n).

  Raises:
    ValueError: if the dimension is not a multiple of the ``batch`` devices.
  """
  n = _batch_devices_in_context()
  if n is None or n == 1:  # Nothing to split: leave the one-device program as it is.
    return tree
  spec = P(*((None,) * axis + (BATCH,)))

  def leaf(x):
    if x.ndim <= axis:
      return x
    if x.shape[axis] % n:
      raise divisibility_error(name, x.shape[axis], n,
                               allowed=allowed.format(n=n) if allowed else None)
    return jax.lax.with_sharding_constraint(x, spec)

  return jax.tree.map(leaf, tree)


def state_sharding(mesh: Mesh, state: Any, seeds: bool) -> Any:
  """Where each leaf of a ``CycleState`` / ``RLState`` lives: a pytree of ``NamedSharding``.

  The env state's batch axis (axis 0, or 1 after a seeds axis) is sharded over ``batch``; with
  ``seeds`` every leaf's axis 0 is sharded over ``seeds``; all else is replicated.

  Args:
    mesh: a ``make_mesh`` mesh.
    state: the state of ONE seed (arrays or ``jax.ShapeDtypeStruct``), with an ``env`` field.
    seeds: whether the state carries a leading seeds axis.
  """
  lead = (SEEDS,) if seeds else ()
  other = NamedSharding(mesh, P(*lead))
  env = NamedSharding(mesh, P(*lead, BATCH))
  return jax.tree.map(lambda _: other, state)._replace(
      env=jax.tree.map(lambda x: env if len(x.shape) else other, state.env))


def to_global(tree: Any, sharding: Any) -> Any:
  """``tree`` as global arrays laid out as ``sharding``: one sharding, or a pytree of them that
  is a prefix of ``tree`` (a sharding stands for every leaf of its subtree).

  Arrays already laid out so pass through; host values (numpy, one-device arrays, the same on
  every process) are placed piecewise (``jax.make_array_from_callback``), which works on one
  process and on several. Tracers pass through (for ``jax.eval_shape``).
  """
  def put(x, s):
    if isinstance(x, jax.core.Tracer):
      return x
    if isinstance(x, jax.Array) and x.sharding.is_equivalent_to(s, x.ndim):
      return x
    value = np.asarray(x)
    return jax.make_array_from_callback(value.shape, s, lambda index: value[index])

  return jax.tree.map(lambda s, subtree: jax.tree.map(lambda x: put(x, s), subtree), sharding,
                      tree)


def to_host(tree: Any) -> Any:
  """``tree`` as numpy arrays with every element, also from arrays spread over processes.

  A collective with several processes: every process must call it.
  """
  def get(x):
    if isinstance(x, jax.Array) and not x.is_fully_addressable and not x.is_fully_replicated:
      return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)

  return jax.tree.map(get, tree)


class ShardedProgram(NamedTuple):
  """A ``loop.Cycle`` or ``rl.Trainer`` compiled for a mesh; the functions take host or global
  arrays and return global ones.

  Attributes:
    mesh: the mesh.
    init: ``init(key) -> state``, env batch sharded.
    step: ``step(state, key) -> (state, metrics)``.
    run: ``run(state, keys[K]) -> (state, metrics[K])``.
    init_seeds: ``init_seeds(keys[S]) -> states``, ``vmap(init)``, seeds sharded.
    run_seeds: ``run_seeds(states[S], keys[S, K]) -> (states, metrics[S, K])``.
    abstract_state: ``abstract_state(S or None) -> ShapeDtypeStruct`` pytree of the state of S
      seeds (or of one, without the seeds axis), with its shardings: the target of
      ``checkpoint.restore``.
    ask_seeds: ``vmap(Cycle.ask)``, ``(states[S], keys[S]) -> (states, requests[S])`` (None for
      a Trainer); the requests come back replicated, for the host's teacher.
    answer_seeds: ``vmap(Cycle.answer)``, ``(states[S], requests[S], answers[S, t], keys[S])
      -> (states, metrics[S])`` (None for a Trainer).
  """

  mesh: Mesh
  init: Callable
  step: Callable
  run: Callable
  init_seeds: Callable
  run_seeds: Callable
  abstract_state: Callable[[int | None], Any]
  ask_seeds: Callable | None = None
  answer_seeds: Callable | None = None


def shard(program: Any, mesh: Mesh) -> ShardedProgram:
  """Compiles ``program``'s functions for ``mesh`` (jit with in/out shardings).

  Metrics come back replicated (they are small, and every process can read them).

  Args:
    program: a ``loop.Cycle`` or ``rl.Trainer`` (``init``, ``step``, ``run``, ``run_seeds``
      over a state with an ``env`` field).
    mesh: a ``make_mesh`` mesh.

  Raises:
    ValueError: if the number of environments does not divide over the ``batch`` devices;
      the returned ``init_seeds`` / ``run_seeds`` raise it for a number of seeds that does not
      divide over the ``seeds`` devices.
  """
  abstract = jax.eval_shape(program.init, jax.random.PRNGKey(0))
  num_envs = jax.tree.leaves(abstract.env)[0].shape[0]
  if num_envs % mesh.shape[BATCH]:
    raise divisibility_error("num_envs", num_envs, mesh.shape[BATCH])
  one, many = state_sharding(mesh, abstract, False), state_sharding(mesh, abstract, True)
  replicated, by_seed = NamedSharding(mesh, P()), NamedSharding(mesh, P(SEEDS))
  abstract_mesh = mesh.abstract_mesh

  def init(key):
    # Strongly typed leaves, as ``run`` returns them: a weakly typed initial leaf (an optax
    # zeros_like of a weak parameter) would make the second chunk compile the program again.
    def strong(x):
      x = jnp.asarray(x)
      return jax.lax.convert_element_type(x, x.dtype)

    return jax.tree.map(strong, program.init(key))

  def traced_in_mesh(fn):
    def inner(*args):
      with jax.sharding.use_abstract_mesh(abstract_mesh):
        return fn(*args)
    return inner

  def compiled(fn, in_shardings, out_shardings, seeds: bool = False):
    jitted = jax.jit(traced_in_mesh(fn), in_shardings=in_shardings, out_shardings=out_shardings)

    @functools.wraps(jitted)
    def call(*args):
      if seeds:
        n = np.shape(args[-1])[0]
        if n % mesh.shape[SEEDS]:
          raise divisibility_error("seeds", n, mesh.shape[SEEDS], SEEDS)
      return jitted(*to_global(args, in_shardings))

    return call

  ask_seeds = answer_seeds = None
  if hasattr(program, "ask"):  # A Cycle: its labelling rounds can wait for a host teacher.
    ask_seeds = compiled(jax.vmap(program.ask), (many, by_seed), (many, replicated), seeds=True)
    answer_seeds = compiled(jax.vmap(program.answer), (many, replicated, replicated, by_seed),
                            (many, replicated), seeds=True)

  def abstract_state(num_seeds: int | None = None):
    shardings = one if num_seeds is None else many
    lead = () if num_seeds is None else (num_seeds,)
    return jax.tree.map(lambda x, s: jax.ShapeDtypeStruct(lead + x.shape, x.dtype, sharding=s),
                        abstract, shardings)

  return ShardedProgram(
      mesh=mesh,
      init=compiled(init, (replicated,), one),
      step=compiled(program.step, (one, replicated), (one, replicated)),
      run=compiled(program.run, (one, replicated), (one, replicated)),
      init_seeds=compiled(jax.vmap(init), (by_seed,), many, seeds=True),
      run_seeds=compiled(program.run_seeds, (many, by_seed), (many, replicated), seeds=True),
      abstract_state=abstract_state, ask_seeds=ask_seeds, answer_seeds=answer_seeds)
