"""The labelling page: a small ASGI app (Starlette) over a ``LabelStore``.

``make_app(store, token) -> Starlette``. Routes:

    GET  /                the page: two looping clips side by side, four buttons with keyboard
                          shortcuts (left arrow, right arrow, up: tie, down: can't tell), progress
    GET  /api/next        {"query": {"id", "left", "right"} or null, "answered", "requested"}
    POST /api/answer      {"id": ..., "choice": "left" | "right" | "tie" | "cant_tell"}
    GET  /clips/NAME.gif  a clip

Every request must carry the token (``?token=``, header ``X-Label-Token`` or ``Authorization:
Bearer``): 401 without one, 403 with a wrong one. Answers are JSON only (415 otherwise), at most
``MAX_BODY`` bytes (413), with a choice among the four (422); an unknown id is a 404 and an id
already answered otherwise a 409, each with a message; the same answer sent twice is recorded
once (200, ``"recorded": false``). Cross-origin POSTs are refused (403, by ``Origin`` and
``Sec-Fetch-Site``). Clip names match ``[A-Za-z0-9_-]+.gif`` inside the clip folder, nothing else
(no traversal, encoded or not). The page loads nothing from elsewhere: inline script and style
under a Content-Security-Policy with a per-response nonce, and it writes text with
``textContent`` only, so no markup from a title or an id can run.
"""

from __future__ import annotations

import hmac
import html
import json
import os
import re
import secrets

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, HTMLResponse, JSONResponse, Response
from starlette.routing import Route

from infomax.label_server.render import CLIP_MEDIA_TYPE
from infomax.label_server.store import CHOICES, AlreadyAnswered, LabelStore, UnknownQuery

MAX_BODY = 4096
"""Largest accepted answer body, bytes."""
_CLIP_NAME = re.compile(r"[A-Za-z0-9_-]{1,128}\.gif")
_HEADERS = {"X-Content-Type-Options": "nosniff", "Referrer-Policy": "no-referrer",
            "X-Frame-Options": "DENY", "Cross-Origin-Resource-Policy": "same-origin"}


def _error(status: int, message: str) -> JSONResponse:
  return JSONResponse({"error": message}, status_code=status)


class _Guard:
  """ASGI middleware: the token on every request, same-origin POSTs, security headers."""

  def __init__(self, app, token: str):
    self.app = app
    self.token = token.encode()

  def _check(self, request: Request) -> Response | None:
    given = request.query_params.get("token") or request.headers.get("x-label-token")
    auth = request.headers.get("authorization", "")
    if not given and auth.lower().startswith("bearer "):
      given = auth[7:].strip()
    if not given:
      return _error(401, "missing access token: open the URL printed by the run (it ends in "
                         "?token=...)")
    if not hmac.compare_digest(given.encode(), self.token):
      return _error(403, "wrong access token")
    if request.method not in ("GET", "HEAD"):
      origin = request.headers.get("origin")
      host = request.headers.get("host", "")
      if origin is not None and origin not in (f"http://{host}", f"https://{host}"):
        return _error(403, f"cross-origin request refused (Origin {origin!r})")
      site = request.headers.get("sec-fetch-site")
      if site is not None and site not in ("same-origin", "none"):
        return _error(403, f"cross-origin request refused (Sec-Fetch-Site {site!r})")
    return None

  async def __call__(self, scope, receive, send):
    if scope["type"] != "http":
      return await self.app(scope, receive, send)

    async def send_with_headers(message):
      if message["type"] == "http.response.start":
        present = {k.lower() for k, _ in message.get("headers", [])}
        message["headers"] = list(message.get("headers", [])) + [
            (k.lower().encode(), v.encode()) for k, v in _HEADERS.items()
            if k.lower().encode() not in present]
      await send(message)

    refused = self._check(Request(scope))
    if refused is not None:
      return await refused(scope, receive, send_with_headers)
    return await self.app(scope, receive, send_with_headers)


async def _json_body(request: Request):
  if request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
    return _error(415, "send the answer as JSON (Content-Type: application/json)")
  declared = request.headers.get("content-length")
  if declared is not None and (not declared.isdigit() or int(declared) > MAX_BODY):
    return _error(413, f"body too large; allowed: at most {MAX_BODY} bytes")
  body = b""
  async for chunk in request.stream():
    body += chunk
    if len(body) > MAX_BODY:
      return _error(413, f"body too large; allowed: at most {MAX_BODY} bytes")
  try:
    return json.loads(body)
  except (ValueError, UnicodeDecodeError):
    return _error(400, "the body is not valid JSON")


def make_app(store: LabelStore, token: str, title: str | None = None) -> Starlette:
  """The labelling app over ``store``, guarded by ``token``.

  Args:
    store: the queue.
    token: the access token every request must carry.
    title: heading of the page (default: the queue's ``title`` metadata); escaped.
  """

  def page(request: Request) -> Response:
    nonce = secrets.token_urlsafe(16)
    heading = html.escape(title if title is not None else store.meta("title", "infomax labels"))
    body = _PAGE.replace("{{nonce}}", nonce).replace("{{title}}", heading)
    csp = (f"default-src 'none'; script-src 'nonce-{nonce}'; style-src 'nonce-{nonce}'; "
           f"img-src 'self'; connect-src 'self'; base-uri 'none'; form-action 'none'; "
           f"frame-ancestors 'none'")
    return HTMLResponse(body, headers={"Content-Security-Policy": csp,
                                       "Cache-Control": "no-store"})

  def next_query(request: Request) -> Response:
    row = store.next_unanswered()
    answered, requested = store.progress()
    query = None if row is None else {"id": row.id, "left": f"/clips/{row.left_clip}",
                                      "right": f"/clips/{row.right_clip}"}
    return JSONResponse({"query": query, "answered": answered, "requested": requested},
                        headers={"Cache-Control": "no-store"})

  async def answer(request: Request) -> Response:
    data = await _json_body(request)
    if isinstance(data, Response):
      return data
    if not isinstance(data, dict) or not isinstance(data.get("id"), str):
      return _error(422, 'expected {"id": "<query id>", "choice": "left|right|tie|cant_tell"}')
    choice = data.get("choice")
    if choice not in CHOICES:
      return _error(422, f"choice={choice!r} is invalid; allowed: {', '.join(CHOICES)}")
    try:
      recorded = store.submit(data["id"], choice)
    except UnknownQuery:
      return _error(404, f"unknown query id {data['id']!r}")
    except AlreadyAnswered as e:
      return _error(409, str(e))
    answered, requested = store.progress()
    return JSONResponse({"recorded": recorded, "answered": answered, "requested": requested})

  def clip(request: Request) -> Response:
    name = request.path_params["name"]
    if not _CLIP_NAME.fullmatch(name):   # before any path is built from it
      return _error(404, "no such clip")
    path = os.path.realpath(store.clip_path(name))
    if os.path.dirname(path) != os.path.realpath(store.clip_dir) or not os.path.isfile(path):
      return _error(404, "no such clip")
    return FileResponse(path, media_type=CLIP_MEDIA_TYPE,
                        headers={"Cache-Control": "private, max-age=86400"})

  routes = [Route("/", page), Route("/api/next", next_query),
            Route("/api/answer", answer, methods=["POST"]),
            Route("/clips/{name}", clip)]
  app = Starlette(routes=routes)
  app.add_middleware(_Guard, token=token)
  return app


_PAGE = """<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{{title}}</title>
<style nonce="{{nonce}}">
  body { font-family: system-ui, sans-serif; margin: 1.5rem; color: #222; background: #fafafa; }
  h1 { font-size: 1.2rem; margin: 0 0 .5rem; }
  #clips { display: flex; gap: 1.5rem; margin: 1rem 0; }
  figure { margin: 0; text-align: center; }
  img { width: 320px; height: auto; image-rendering: pixelated; border: 1px solid #bbb;
        background: #fff; }
  figcaption { margin-top: .3rem; color: #555; }
  #buttons { display: flex; gap: .6rem; flex-wrap: wrap; }
  button { font-size: 1rem; padding: .5rem .9rem; cursor: pointer; }
  button:disabled { cursor: default; opacity: .5; }
  kbd { border: 1px solid #999; border-radius: 3px; padding: 0 .3rem; background: #fff; }
  #status { margin-top: .8rem; min-height: 1.2rem; color: #555; }
</style>
</head>
<body>
<h1>{{title}}</h1>
<div>Which clip shows the better behaviour? Answered <span id="answered">0</span> /
requested <span id="requested">0</span>.</div>
<div id="clips">
  <figure><img id="left" alt="left clip"><figcaption>left</figcaption></figure>
  <figure><img id="right" alt="right clip"><figcaption>right</figcaption></figure>
</div>
<div id="buttons">
  <button data-choice="left"><kbd>&larr;</kbd> left is better</button>
  <button data-choice="right"><kbd>&rarr;</kbd> right is better</button>
  <button data-choice="tie"><kbd>&uarr;</kbd> tie</button>
  <button data-choice="cant_tell"><kbd>&darr;</kbd> can't tell</button>
</div>
<div id="status"></div>
<script nonce="{{nonce}}">
"use strict";
const token = new URLSearchParams(location.search).get("token") || "";
const keys = {ArrowLeft: "left", ArrowRight: "right", ArrowUp: "tie", ArrowDown: "cant_tell"};
const buttons = Array.from(document.querySelectorAll("button[data-choice]"));
let current = null;
let busy = false;
let timer = null;

function el(id) { return document.getElementById(id); }
function say(text) { el("status").textContent = text; }
function withToken(path) { return path + "?token=" + encodeURIComponent(token); }
function enable(on) { buttons.forEach(b => { b.disabled = !on; }); }

async function call(path, options) {
  options = options || {};
  options.headers = Object.assign({"X-Label-Token": token}, options.headers || {});
  options.cache = "no-store";
  const response = await fetch(path, options);
  let body = {};
  try { body = await response.json(); } catch (e) { body = {}; }
  return {ok: response.ok, status: response.status, body: body};
}

function show(state) {
  el("answered").textContent = String(state.answered);
  el("requested").textContent = String(state.requested);
  const query = state.query;
  if (!query) {
    current = null;
    enable(false);
    el("left").removeAttribute("src");
    el("right").removeAttribute("src");
    say("No query waiting; new ones appear here when the run asks.");
    return false;
  }
  if (!current || current.id !== query.id) {
    current = query;
    el("left").src = withToken(query.left);
    el("right").src = withToken(query.right);
  }
  enable(true);
  say("");
  return true;
}

async function refresh() {
  clearTimeout(timer);
  try {
    const r = await call("/api/next");
    if (!r.ok) { say(r.body.error || ("error " + r.status)); return; }
    if (!show(r.body)) { timer = setTimeout(refresh, 2000); }
  } catch (e) {
    say("The labelling server is not reachable; retrying.");
    timer = setTimeout(refresh, 3000);
  }
}

async function choose(choice) {
  if (!current || busy) { return; }
  busy = true;
  enable(false);
  try {
    const r = await call("/api/answer", {
      method: "POST", headers: {"Content-Type": "application/json"},
      body: JSON.stringify({id: current.id, choice: choice})});
    if (!r.ok && r.status !== 409) { say(r.body.error || ("error " + r.status)); }
  } catch (e) {
    say("Not saved: the labelling server is not reachable.");
  } finally {
    busy = false;
    await refresh();
  }
}

buttons.forEach(b => b.addEventListener("click", () => choose(b.dataset.choice)));
document.addEventListener("keydown", e => {
  const choice = keys[e.key];
  if (choice) { e.preventDefault(); if (!e.repeat) { choose(choice); } }
});
refresh();
</script>
</body>
</html>
"""
