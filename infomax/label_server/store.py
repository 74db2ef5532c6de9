"""Durable storage of a labelling queue: SQLite (WAL, synchronous=FULL) in one folder.

A queue folder holds ``labels.sqlite``, the clips (``clips/``) and the access token
(``access.py``). Table ``queries`` has one row per published query (its id, round, position and
the two clip files); table ``answers`` has one row per answered query, keyed by the query id, so
a double click or a resubmit cannot make a second row. Every write is its own transaction and
returns only after the commit, which with ``synchronous=FULL`` has reached the disk: a label
acknowledged to the page survives a kill -9 of the server or of the run. A restarted run
publishes its round again (``INSERT OR IGNORE``: ids are deterministic) and finds the answers
already given.
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
import time
from typing import Iterator, NamedTuple, Sequence

from infomax.reward.preference import ANSWER_CANT_TELL, ANSWER_LEFT, ANSWER_RIGHT, ANSWER_TIE

CHOICES = {"left": ANSWER_LEFT, "right": ANSWER_RIGHT, "tie": ANSWER_TIE,
           "cant_tell": ANSWER_CANT_TELL}
"""The page's four answers and their ``ANSWER_*`` codes."""

DB_NAME = "labels.sqlite"
CLIP_DIR = "clips"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS queries (
  id TEXT PRIMARY KEY,
  round INTEGER NOT NULL,
  position INTEGER NOT NULL,
  left_clip TEXT NOT NULL,
  right_clip TEXT NOT NULL,
  published REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS answers (
  query_id TEXT PRIMARY KEY REFERENCES queries(id),
  choice TEXT NOT NULL CHECK (choice IN ('left', 'right', 'tie', 'cant_tell')),
  answered REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""


class QueryRow(NamedTuple):
  """A published query: its id, labelling round, position in the round and clip file names."""

  id: str
  round: int
  position: int
  left_clip: str
  right_clip: str


class UnknownQuery(KeyError):
  """No query has this id."""


class AlreadyAnswered(ValueError):
  """The query was answered before with another choice."""


class LabelStore:
  """A labelling queue in ``directory`` (created if missing); safe across threads and processes.

  Each call opens its own connection, so the run, the server's worker threads and a standalone
  server process can share one queue.
  """

  def __init__(self, directory: str):
    self.directory = os.path.abspath(directory)
    self.path = os.path.join(self.directory, DB_NAME)
    self.clip_dir = os.path.join(self.directory, CLIP_DIR)
    os.makedirs(self.clip_dir, exist_ok=True)
    with self._connect() as db:
      db.execute("PRAGMA journal_mode=WAL")
      db.executescript(_SCHEMA)

  @contextlib.contextmanager
  def _connect(self) -> Iterator[sqlite3.Connection]:
    db = sqlite3.connect(self.path, timeout=30, isolation_level=None)
    try:
      db.execute("PRAGMA synchronous=FULL")
      db.execute("PRAGMA foreign_keys=ON")
      yield db
    finally:
      db.close()

  def set_meta(self, key: str, value: str) -> None:
    with self._connect() as db:
      db.execute("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", (key, value))

  def meta(self, key: str, default: str = "") -> str:
    with self._connect() as db:
      row = db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
    return row[0] if row else default

  def publish(self, queries: Sequence[QueryRow]) -> None:
    """Adds queries in one transaction; ids already present are left as they are."""
    now = time.time()
    with self._connect() as db:
      db.execute("BEGIN IMMEDIATE")
      db.executemany(
          "INSERT OR IGNORE INTO queries (id, round, position, left_clip, right_clip, published)"
          " VALUES (?, ?, ?, ?, ?, ?)", [(*q, now) for q in queries])
      db.execute("COMMIT")

  def submit(self, query_id: str, choice: str) -> bool:
    """Records an answer, durably, before returning.

    Returns:
      True for a new answer; False if the same answer was recorded before (idempotent).

    Raises:
      ValueError: if ``choice`` is not one of ``CHOICES``.
      UnknownQuery: if no query has this id.
      AlreadyAnswered: if the query was answered with another choice.
    """
    if choice not in CHOICES:
      raise ValueError(f"choice={choice!r} is invalid; allowed: {', '.join(CHOICES)}")
    with self._connect() as db:
      db.execute("BEGIN IMMEDIATE")
      try:
        if db.execute("SELECT 1 FROM queries WHERE id = ?", (query_id,)).fetchone() is None:
          raise UnknownQuery(query_id)
        row = db.execute("SELECT choice FROM answers WHERE query_id = ?", (query_id,)).fetchone()
        if row is not None:
          if row[0] != choice:
            raise AlreadyAnswered(f"query {query_id!r} was already answered {row[0]!r}")
          return False
        db.execute("INSERT INTO answers (query_id, choice, answered) VALUES (?, ?, ?)",
                   (query_id, choice, time.time()))
        db.execute("COMMIT")
        return True
      finally:
        if db.in_transaction:
          db.execute("ROLLBACK")

  def answers(self, ids: Sequence[str]) -> dict[str, str]:
    """The recorded choices of those of ``ids`` that are answered."""
    with self._connect() as db:
      rows = db.execute(
          f"SELECT query_id, choice FROM answers WHERE query_id IN ({','.join('?' * len(ids))})",
          tuple(ids)).fetchall() if ids else []
    return dict(rows)

  def next_unanswered(self) -> QueryRow | None:
    """The oldest published query without an answer (by round, then position)."""
    with self._connect() as db:
      row = db.execute(
          "SELECT id, round, position, left_clip, right_clip FROM queries WHERE id NOT IN "
          "(SELECT query_id FROM answers) ORDER BY round, position LIMIT 1").fetchone()
    return QueryRow(*row) if row else None

  def progress(self) -> tuple[int, int]:
    """(answered, requested) over the whole queue."""
    with self._connect() as db:
      answered = db.execute("SELECT COUNT(*) FROM answers").fetchone()[0]
      requested = db.execute("SELECT COUNT(*) FROM queries").fetchone()[0]
    return answered, requested

  def clip_path(self, name: str) -> str:
    return os.path.join(self.clip_dir, name)
