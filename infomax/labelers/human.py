"""A human teacher, on the host: a round's queries become clips in a ``LabelStore``; the answers
come back from the labelling page (``infomax.label_server``).

The compiled cycle stops at the labelling boundary (``Cycle.ask``), the host calls
``HumanTeacher.answers(round, request)``, which renders both segments of every asked pair (cached
on disk: a restarted run reuses them), publishes the pairs and waits for every answer, then
resumes the compiled cycle with them (``Cycle.answer``). Query ids are
``r<round>-s<seed>-<slot>``: a run resumed from a checkpoint before the round asks the same pairs
under the same ids (the cycle is deterministic) and finds the answers already given.
"""

from __future__ import annotations

import os
import time
from typing import Callable

import numpy as np

from infomax.label_server.render import CLIP_SUFFIX, ClipRenderer
from infomax.label_server.store import CHOICES, LabelStore, QueryRow
from infomax.reward.preference import ANSWER_CANT_TELL


class LabelTimeout(TimeoutError):
  """Some queries of a round were not answered in time."""

  def __init__(self, round_index: int, missing: int, total: int, timeout_s: float):
    self.round_index, self.missing, self.total, self.timeout_s = (round_index, missing, total,
                                                                  timeout_s)
    super().__init__(f"labelling round {round_index}: {missing} of {total} queries unanswered "
                     f"after {timeout_s:g} s")


class HumanTeacher:
  """Publishes labelling rounds to ``store`` and waits for their answers.

  Args:
    store: the queue the page serves.
    renderer: clips of the environment's segments.
    timeout_s: longest wait for a round's answers.
    poll_s: seconds between looks at the store.
  """

  def __init__(self, store: LabelStore, renderer: ClipRenderer, timeout_s: float,
               poll_s: float = 0.2):
    if not timeout_s > 0:
      raise ValueError(f"timeout_s={timeout_s!r} is invalid; allowed: a number > 0")
    self.store, self.renderer, self.timeout_s, self.poll_s = store, renderer, timeout_s, poll_s

  def _clip(self, name: str, qpos: np.ndarray) -> str:
    path = self.store.clip_path(name)
    if not os.path.exists(path):
      tmp = f"{path}.{os.getpid()}.tmp"
      with open(tmp, "wb") as f:
        f.write(self.renderer.clip(qpos))
      os.replace(tmp, path)  # the page never sees half a clip
    return name

  def publish(self, round_index: int, request) -> dict[tuple[int, int], str]:
    """Renders and publishes the asked pairs of a ``LabelRequest`` batched over seeds [S, t].

    Returns:
      The query id of each asked (seed, slot).
    """
    asked = np.asarray(request.asked)
    qpos1, qpos2 = np.asarray(request.qpos1), np.asarray(request.qpos2)   # [S, t, T, nq]
    seeds, top_t = asked.shape
    ids, rows = {}, []
    for s in range(seeds):
      for i in np.flatnonzero(asked[s]):
        qid = f"r{round_index:04d}-s{s}-{i:03d}"
        left = self._clip(f"{qid}-left{CLIP_SUFFIX}", qpos1[s, i])
        right = self._clip(f"{qid}-right{CLIP_SUFFIX}", qpos2[s, i])
        rows.append(QueryRow(qid, round_index, s * top_t + int(i), left, right))
        ids[s, int(i)] = qid
    self.store.publish(rows)
    return ids

  def wait(self, round_index: int, ids: list[str],
           should_stop: Callable[[], bool] = lambda: False) -> dict[str, str] | None:
    """Waits until every id is answered; None if ``should_stop()`` turned true first.

    Raises:
      LabelTimeout: after ``timeout_s`` with answers missing.
    """
    deadline = time.monotonic() + self.timeout_s
    while True:
      got = self.store.answers(ids)
      if len(got) == len(ids):
        return got
      if should_stop():
        return None
      if time.monotonic() > deadline:
        raise LabelTimeout(round_index, len(ids) - len(got), len(ids), self.timeout_s)
      time.sleep(self.poll_s)

  def answers(self, round_index: int, request,
              should_stop: Callable[[], bool] = lambda: False) -> np.ndarray | None:
    """Publishes a round and waits: answer codes [S, t] int32 (can't-tell where not asked), or
    None if ``should_stop()`` turned true while waiting.

    Raises:
      LabelTimeout: after ``timeout_s`` with answers missing.
    """
    ids = self.publish(round_index, request)
    got = self.wait(round_index, list(ids.values()), should_stop)
    if got is None:
      return None
    out = np.full(np.shape(request.asked), ANSWER_CANT_TELL, np.int32)
    for (s, i), qid in ids.items():
      out[s, i] = CHOICES[got[qid]]
    return out
