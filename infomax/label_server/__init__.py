"""Labelling by hand: clips of the queried segments, a local web page, durable answers.

``LabelStore`` (SQLite queue), ``make_clip_renderer`` (MuJoCo offscreen / point_nav in 2-D, GIF
clips), ``make_app`` (the Starlette page, token-guarded), ``start`` (uvicorn in a thread) and
``load_or_create_token``. ``python -m infomax.label_server --queue DIR`` serves a queue alone.
"""

from infomax.label_server.access import load_or_create_token
from infomax.label_server.app import make_app
from infomax.label_server.render import ClipRenderer, encode_gif, make_clip_renderer
from infomax.label_server.serve import RunningServer, page_url, start
from infomax.label_server.store import CHOICES, LabelStore, QueryRow

__all__ = ["CHOICES", "ClipRenderer", "LabelStore", "QueryRow", "RunningServer", "encode_gif",
           "load_or_create_token", "make_app", "make_clip_renderer", "page_url", "start"]

