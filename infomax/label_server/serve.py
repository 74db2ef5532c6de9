"""Running the labelling app with uvicorn: in a background thread (the run) or in the foreground
(``python -m infomax.label_server``)."""

from __future__ import annotations

import socket
import threading
import time
import urllib.parse
from typing import Callable, NamedTuple

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765


class RunningServer(NamedTuple):
  """A server started by ``start``: its address and a ``stop()`` that waits for it to end."""

  host: str
  port: int
  stop: Callable[[], None]


def bind(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> socket.socket:
  """A listening TCP socket on (host, port); port 0 picks a free one.

  Raises:
    OSError: if the address is taken or cannot be bound (the message names it).
  """
  family = socket.AF_INET6 if ":" in host else socket.AF_INET
  sock = socket.socket(family, socket.SOCK_STREAM)
  sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
  try:
    sock.bind((host, port))
  except OSError as e:
    sock.close()
    raise OSError(e.errno, f"cannot listen on {host}:{port} ({e.strerror}); pick another port")
  sock.listen(64)
  return sock


def page_url(host: str, port: int, token: str) -> str:
  """The page's URL with the token, the one to open."""
  shown = f"[{host}]" if ":" in host else host
  return f"http://{shown}:{port}/?token={urllib.parse.quote(token)}"


def _server(app):
  import uvicorn

  config = uvicorn.Config(app, log_level="warning", lifespan="off", access_log=False)
  return uvicorn.Server(config)


def serve_forever(app, sock: socket.socket) -> None:
  """Serves ``app`` on ``sock`` in this thread until SIGINT / SIGTERM."""
  _server(app).run(sockets=[sock])


def start(app, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
          timeout_s: float = 30.0) -> RunningServer:
  """Serves ``app`` from a daemon thread; returns once it accepts connections.

  Raises:
    OSError: if the address cannot be bound.
    RuntimeError: if the server does not start within ``timeout_s``.
  """
  sock = bind(host, port)
  server = _server(app)
  thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True,
                            name="infomax-label-server")
  thread.start()
  deadline = time.monotonic() + timeout_s
  while not server.started:
    if not thread.is_alive() or time.monotonic() > deadline:
      sock.close()
      raise RuntimeError(f"the labelling server on {host}:{port} did not start")
    time.sleep(0.02)

  def stop():
    server.should_exit = True
    thread.join(timeout=10)
    sock.close()

  return RunningServer(host=host, port=sock.getsockname()[1], stop=stop)
