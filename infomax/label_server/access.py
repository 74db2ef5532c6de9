"""The per-run access token: random, kept in a file of mode 0600 in the queue folder."""

from __future__ import annotations

import os
import secrets

TOKEN_FILE = "token"


def load_or_create_token(directory: str) -> str:
  """The token in ``directory/token``, created (32 random bytes, URL-safe) if missing.

  The file is created with mode 0600 in one step (``O_EXCL``), so the token is never readable by
  other users, not even briefly. A restarted run reuses its token.
  """
  path = os.path.join(directory, TOKEN_FILE)
  os.makedirs(directory, exist_ok=True)
  try:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
  except FileExistsError:
    with open(path) as f:
      token = f.read().strip()
    if not token:
      raise ValueError(f"{path} is empty; delete it to make a new token")
    return token
  token = secrets.token_urlsafe(32)
  with os.fdopen(fd, "w") as f:
    f.write(token + "\n")
  return token
