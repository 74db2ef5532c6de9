"""``python -m infomax.label_server --queue DIR``: serve a labelling queue on its own.

The queue folder is the one a run with ``--teacher human`` writes (``OUT/labels``): the SQLite
database, the clips and the access token (created here if missing, mode 0600). Useful to label a
queue while the run is stopped, or from a server started apart from the run (then start the run
with ``--label-port 0`` or another port so the two do not collide).
"""

from __future__ import annotations

import argparse
import sys

from infomax.label_server.serve import DEFAULT_HOST, DEFAULT_PORT


def build_parser() -> argparse.ArgumentParser:
  p = argparse.ArgumentParser(
      prog="python -m infomax.label_server",
      description="Serve the labelling page of a queue folder: two looping clips side by side, "
                  "answered with the arrow keys (left, right, up: tie, down: can't tell).")
  p.add_argument("--queue", required=True, metavar="DIR",
                 help="queue folder (a run's OUT/labels): labels.sqlite, clips/, token")
  p.add_argument("--host", default=DEFAULT_HOST,
                 help="address to listen on (default: %(default)s, this machine only)")
  p.add_argument("--port", type=int, default=DEFAULT_PORT,
                 help="TCP port; 0 picks a free one (default: %(default)s)")
  p.add_argument("--title", default=None, help="page heading (default: the queue's own)")
  return p


def main(argv=None) -> int:
  args = build_parser().parse_args(argv)
  from infomax.label_server.access import load_or_create_token
  from infomax.label_server.app import make_app
  from infomax.label_server.serve import bind, page_url, serve_forever
  from infomax.label_server.store import LabelStore

  store = LabelStore(args.queue)
  token = load_or_create_token(store.directory)
  try:
    sock = bind(args.host, args.port)
  except OSError as e:
    print(f"python -m infomax.label_server: error: {e.strerror}", file=sys.stderr)
    return 2
  answered, requested = store.progress()
  print(f"labelling page ({answered} / {requested} answered): "
        f"{page_url(args.host, sock.getsockname()[1], token)}", flush=True)
  serve_forever(make_app(store, token, args.title), sock)
  return 0


if __name__ == "__main__":
  sys.exit(main())
