"""Labelling by hand: the token, idempotent and durable answers, bad input, the page, clips, and
the human loop end to end (timeout, then resume with answers given over HTTP; and a person's
keys pressed on the page in headless Chromium, through Playwright)."""

import io
import json
import os
import re
import shutil
import signal
import socket
import sqlite3
import stat
import subprocess
import sys
import threading
import time
import types

import httpx
import numpy as np
import pytest
from PIL import Image
from starlette.testclient import TestClient

from infomax.envs import make_env
from infomax.label_server import (LabelStore, QueryRow, load_or_create_token, make_app,
                                  make_clip_renderer)
from infomax.label_server.render import encode_gif, point_nav_frames

TOKEN = "test-token"


def _store(tmp_path, n=2):
  store = LabelStore(str(tmp_path / "labels"))
  rows = [QueryRow(f"r0000-s0-{i:03d}", 0, i, f"q{i}-left.gif", f"q{i}-right.gif")
          for i in range(n)]
  frames = np.zeros((2, 8, 8, 3), np.uint8)
  for row in rows:
    for name in (row.left_clip, row.right_clip):
      with open(store.clip_path(name), "wb") as f:
        f.write(encode_gif(frames, 10))
  store.publish(rows)
  return store, rows


def _client(store, title=None):
  return TestClient(make_app(store, TOKEN, title), base_url="http://127.0.0.1:8765")


def _rows(store):
  with sqlite3.connect(store.path) as db:
    return db.execute("SELECT query_id, choice FROM answers ORDER BY query_id").fetchall()


def test_every_route_needs_the_token(tmp_path):
  store, rows = _store(tmp_path)
  client = _client(store)
  for path in ("/", "/api/next", f"/clips/{rows[0].left_clip}", "/nowhere"):
    assert client.get(path).status_code == 401, path
    assert client.get(path, params={"token": "wrong"}).status_code == 403, path
  assert client.post("/api/answer", json={"id": rows[0].id, "choice": "left"}).status_code == 401
  assert client.get("/", params={"token": TOKEN}).status_code == 200
  assert client.get("/api/next", headers={"X-Label-Token": TOKEN}).status_code == 200
  assert client.get("/api/next", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
  assert _rows(store) == []


def test_token_file_is_private_and_reused(tmp_path):
  token = load_or_create_token(str(tmp_path))
  assert stat.S_IMODE(os.stat(tmp_path / "token").st_mode) == 0o600
  assert len(token) >= 32 and load_or_create_token(str(tmp_path)) == token


def test_submit_is_idempotent_and_bad_input_is_refused(tmp_path):
  store, rows = _store(tmp_path)
  client = _client(store)
  auth = {"X-Label-Token": TOKEN}

  def post(body, **kw):
    return client.post("/api/answer", json=body, headers={**auth, **kw.pop("headers", {})}, **kw)

  first = post({"id": rows[0].id, "choice": "left"})
  again = post({"id": rows[0].id, "choice": "left"})   # a double click
  assert first.status_code == again.status_code == 200
  assert first.json()["recorded"] and not again.json()["recorded"]
  assert _rows(store) == [(rows[0].id, "left")]
  assert first.json()["answered"] == 1 and first.json()["requested"] == 2
  other = post({"id": rows[0].id, "choice": "right"})
  assert other.status_code == 409 and "already answered" in other.json()["error"]
  unknown = post({"id": "r9999-s0-000", "choice": "left"})
  assert unknown.status_code == 404 and "unknown query id" in unknown.json()["error"]
  bad = post({"id": rows[1].id, "choice": "maybe"})
  assert bad.status_code == 422 and "cant_tell" in bad.json()["error"]
  assert post({"id": 3}).status_code == 422
  form = client.post("/api/answer", data={"id": rows[1].id, "choice": "left"}, headers=auth)
  assert form.status_code == 415
  big = client.post("/api/answer", content=b"{" + b" " * 5000 + b"}",
                    headers={**auth, "Content-Type": "application/json"})
  assert big.status_code == 413
  broken = client.post("/api/answer", content=b"{not json",
                       headers={**auth, "Content-Type": "application/json"})
  assert broken.status_code == 400
  cross = post({"id": rows[1].id, "choice": "left"}, headers={"Origin": "http://evil.example"})
  assert cross.status_code == 403 and "cross-origin" in cross.json()["error"]
  site = post({"id": rows[1].id, "choice": "left"}, headers={"Sec-Fetch-Site": "cross-site"})
  assert site.status_code == 403
  assert _rows(store) == [(rows[0].id, "left")]
  same = post({"id": rows[1].id, "choice": "cant_tell"},
              headers={"Origin": "http://127.0.0.1:8765", "Sec-Fetch-Site": "same-origin"})
  assert same.status_code == 200
  assert client.get("/api/next", headers=auth).json() == {"query": None, "answered": 2,
                                                          "requested": 2}


def test_clips_are_served_without_traversal(tmp_path):
  store, rows = _store(tmp_path)
  client = _client(store)
  ok = client.get(f"/clips/{rows[0].left_clip}", params={"token": TOKEN})
  assert ok.status_code == 200 and ok.headers["content-type"] == "image/gif"
  assert ok.headers["x-content-type-options"] == "nosniff"
  (tmp_path / "secret.gif").write_bytes(b"GIF89a")
  for path in ("/clips/..%2Fsecret.gif", "/clips/%2e%2e%2f%2e%2e%2fsecret.gif",
               "/clips/..%252Fsecret.gif", "/clips/..", "/clips/token", "/clips/..%5Ctoken",
               "/clips/%2e%2e", "/clips/q0-left.gif%00.png", "/clips/nothere.gif"):
    r = client.get(path, params={"token": TOKEN})
    # (The client resolves bare dot segments itself, so "/clips/.." reaches the page.)
    assert r.status_code in (200, 404) and b"GIF" not in r.content, path
    assert r.headers["content-type"] != "image/gif", path


def test_page_loads_nothing_from_elsewhere_and_escapes_text(tmp_path):
  store, rows = _store(tmp_path)
  evil = '<script>alert("x")</script><img src=x onerror=alert(1)>'
  r = _client(store, title=evil).get("/", params={"token": TOKEN})
  page = r.text
  assert not re.search(r"https?://", page), "the page must not reference other hosts"
  assert "<script>alert" not in page and "<img src=x" not in page
  assert "&lt;script&gt;alert" in page
  csp = r.headers["content-security-policy"]
  assert "default-src 'none'" in csp and "script-src 'nonce-" in csp
  nonce = re.search(r"'nonce-([^']+)'", csp).group(1)
  assert page.count(f'nonce="{nonce}"') == 2   # the inline style and script, nothing else runs
  for key in ("ArrowLeft", "ArrowRight", "ArrowUp", "ArrowDown", "cant_tell", "tie"):
    assert key in page
  assert 'id="answered"' in page and 'id="requested"' in page
  assert "textContent" in page and "innerHTML" not in page


def test_answer_survives_kill9_of_the_server(tmp_path):
  store, rows = _store(tmp_path)
  token = load_or_create_token(store.directory)
  cmd = [sys.executable, "-m", "infomax.label_server", "--queue", store.directory, "--port", "0"]
  proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
  try:
    url = None
    for line in proc.stdout:   # import-time chatter may come first
      url = re.search(r"(http://\S+)/\?token=(\S+)", line)
      if url:
        break
    assert url and url.group(2) == token
    r = httpx.post(f"{url.group(1)}/api/answer", json={"id": rows[1].id, "choice": "tie"},
                   headers={"X-Label-Token": token}, timeout=30)
    assert r.status_code == 200 and r.json()["recorded"]
  finally:
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    proc.stdout.close()
    proc.stderr.close()
  assert proc.returncode == -signal.SIGKILL
  reopened = LabelStore(store.directory)
  with sqlite3.connect(reopened.path) as db:
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
  assert reopened.answers([r.id for r in rows]) == {rows[1].id: "tie"}
  assert reopened.next_unanswered().id == rows[0].id and reopened.progress() == (1, 2)


def _decoded_frames(gif: bytes) -> int:
  image = Image.open(io.BytesIO(gif))
  assert image.format == "GIF" and image.info.get("loop") == 0   # loops forever
  return image.n_frames


def test_point_nav_clip_has_one_frame_per_step():
  env = make_env("point_nav")
  renderer = make_clip_renderer(env)
  path = np.stack([np.linspace(0, 2, 7), np.linspace(0, -1, 7)], -1)      # [T = 7, 2]
  frames = renderer.frames(path)
  assert frames.shape == (7, 160, 160, 3) and frames.dtype == np.uint8
  assert not np.array_equal(frames[0], frames[-1])   # the point moves
  assert _decoded_frames(renderer.clip(path)) == 7
  # The point is drawn where the position says: (2, -1) in a 6 x 6 box, y up.
  x, y = 6 + (2 + 3) * (148 / 6), 6 + (3 + 1) * (148 / 6)
  assert tuple(point_nav_frames(path, 6.0, (-1.5, 1.5))[-1][round(y), round(x)]) == (30, 80, 200)


@pytest.mark.skipif(os.environ.get("MUJOCO_GL") == "disable",
                    reason="no offscreen OpenGL backend works here (conftest probed EGL and OSMesa; "
                           "Debian: libegl1 libegl-mesa0 or libosmesa6)")
def test_mujoco_clip_renders_offscreen():
  # Brax's pendulum model itself: building the MJX env would cost a minute on a slow CPU, and the
  # renderer reads only its name and ``unwrapped.sys.mj_model``.
  import brax
  import mujoco

  xml = os.path.join(os.path.dirname(brax.__file__), "envs", "assets", "inverted_pendulum.xml")
  model = mujoco.MjModel.from_xml_path(xml)
  env = types.SimpleNamespace(name="pendulum",
                              unwrapped=types.SimpleNamespace(sys=types.SimpleNamespace(
                                  mj_model=model)))
  renderer = make_clip_renderer(env, width=64, height=48)
  try:
    qpos = model.qpos0 + np.linspace(0, 0.8, 5)[:, None] * np.ones(model.nq)  # [T = 5, nq]
    frames = renderer.frames(qpos)
    gif = renderer.clip(qpos)
  finally:
    renderer.close()
  assert frames.shape == (5, 48, 64, 3) and frames.std() > 0
  assert not np.array_equal(frames[0], frames[-1])   # the pole moved
  assert _decoded_frames(gif) == 5


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


def _human_args(out, port, *extra):
  return ["--env", "point_nav", "--teacher", "human", "--query", "random", "--cycles", "4",
          "--labels", "6", "--label-every", "2", "--schedule", "constant", "--num-envs", "8",
          "--unroll-length", "20", "--segment-length", "10", "--candidates", "8", "--chunk", "2",
          "--eval-envs", "4", "--no-progress", "--label-port", str(port), "--out", str(out),
          *extra]


def _cli(*args, **kw):
  return subprocess.run([sys.executable, "-m", "infomax.run", *args], capture_output=True,
                        text=True, timeout=900, **kw)


@pytest.mark.slow  # 63 s on one core; .ci/run runs the slow set after the default one.
def test_human_loop_times_out_then_resumes_with_answers_over_http(tmp_path):
  out = tmp_path / "run"
  # Nobody answers: the first round (cycle 0) waits 1 s, then the run saves and stops.
  first_run = _cli(*_human_args(out, _free_port(), "--label-timeout", "1"))
  assert first_run.returncode == 1, first_run.stderr
  err = first_run.stderr
  assert "labelling round 0: 3 of 3 queries unanswered after 1 s" in err
  assert f"--resume {out}" in err and "--label-timeout 1" in err
  store = LabelStore(str(out / "labels"))
  assert store.progress() == (0, 3)
  first = store.next_unanswered()
  assert store.submit(first.id, "right")       # answered while the run was stopped

  port = _free_port()
  token = (out / "labels" / "token").read_text().strip()
  answers = {}
  stop = threading.Event()
  choices = ["left", "right", "tie", "cant_tell", "left"]

  def labeller():   # a person at the page: answer whatever it shows, over HTTP
    auth = {"X-Label-Token": token}
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=auth, timeout=10) as http:
      while not stop.is_set():
        try:
          query = http.get("/api/next").json()["query"]
        except httpx.TransportError:   # not listening yet
          time.sleep(0.1)
          continue
        if query is None:
          time.sleep(0.1)
          continue
        assert http.get(query["left"]).headers["content-type"] == "image/gif"
        choice = choices[len(answers) % len(choices)]
        r = http.post("/api/answer", json={"id": query["id"], "choice": choice})
        assert r.status_code == 200, r.text
        answers[query["id"]] = choice

  thread = threading.Thread(target=labeller, daemon=True)
  thread.start()
  try:
    captured = _cli("--resume", str(out), "--no-progress", "--label-port", str(port),
                    "--label-timeout", "300")   # a broken labeller fails, not hangs
  finally:
    stop.set()
    thread.join(timeout=10)
  assert captured.returncode == 0, captured.stderr
  assert f"http://127.0.0.1:{port}/?token={token}" in captured.stdout
  # 6 labels over rounds at cycles 0 and 2; the first one was answered before the resume.
  assert first.id not in answers and len(answers) == 5
  stored = store.answers([first.id, *answers])
  assert stored == {first.id: "right", **answers}
  summary = json.loads((out / "summary.json").read_text())
  skipped = sum(c == "cant_tell" for c in stored.values())
  assert summary["queries"] == 6 and summary["skipped"] == skipped
  assert summary["labels_kept"] == 6 - skipped
  rows = [json.loads(line) for line in open(out / "metrics.jsonl")]
  assert [r["cycle"] for r in rows] == [1, 2, 3, 4]
  assert [r["queries"] for r in rows] == [3, 3, 6, 6]
  # The policy clip: the 50-step episode at 10 frames a second (Pillow merges repeated frames
  # into longer ones, so count time, not frames).
  clip = Image.open(io.BytesIO((out / "policy.gif").read_bytes()))
  durations = []
  for i in range(clip.n_frames):
    clip.seek(i)
    durations.append(clip.info["duration"])
  assert sum(durations) == 50 * 100


def test_ask_then_answer_with_the_oracles_answers_equals_step():
  # The human path splits a labelling cycle at the labelling boundary; given the answers the
  # compiled oracle would give, the two halves must compute what ``step`` computes.
  import dataclasses

  import jax
  import jax.numpy as jnp

  from infomax.config import LoopConfig, QueryConfig, RewardConfig
  from infomax.labelers.synthetic import TeacherConfig, label
  from infomax.loop import make_cycle
  from infomax.presets import preset
  from infomax.rl import make_optimizer

  pre = preset("point_nav")
  env = make_env("point_nav", **pre.env_overrides)
  rl = dataclasses.replace(pre.rl, num_envs=4, unroll_length=10)
  opt = make_optimizer(env, rl, dataclasses.replace(pre.ppo, num_minibatches=2))
  loop = LoopConfig(num_cycles=1, label_budget=3, label_every=1, schedule="constant",
                    reward_fit_steps=3)
  query = QueryConfig(scheme="random", segment_length=5, num_candidates=6, top_t=3)
  cycle = make_cycle(env, rl, opt, loop, RewardConfig(batch_size=4, num_samples=2), query)
  state = jax.jit(cycle.init)(jax.random.PRNGKey(0))
  key = jax.random.PRNGKey(1)
  ref, m_ref = jax.jit(cycle.step)(state, key)

  mid, request = jax.jit(cycle.ask)(state, key)
  assert request.qpos1.shape == (3, 5, 2) and bool(request.asked.all())
  # The segments' physics positions are point_nav's positions, i.e. its observations.
  np.testing.assert_array_equal(request.qpos1, request.query.seg1[..., :2])
  k_teach = jax.random.split(jax.random.split(key, 4)[3], 6)[2]   # the step's teacher key
  oracle = label(TeacherConfig(), jnp.stack([request.query.true_reward1,
                                             request.query.true_reward2], 1), k_teach).answer
  after, m = jax.jit(cycle.answer)(mid, request, oracle, key)
  for a, b in zip(jax.tree.leaves(ref), jax.tree.leaves(after)):
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
  assert m.keys() == m_ref.keys()
  for k in m:
    np.testing.assert_allclose(m[k], m_ref[k], rtol=1e-5, atol=1e-6, err_msg=k)
  assert int(after.labels.count) == 3 and int(after.cycle) == 1


def _chromium():
  """Debian's chromium (installed by .ci/run) and Playwright's sync API, or a skip."""
  path = shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium")
                                      else None)
  try:
    from playwright.sync_api import sync_playwright
  except ImportError:
    sync_playwright = None
  if path is None or sync_playwright is None:
    pytest.skip("needs Debian's chromium and the playwright wheel (.ci/run installs both); "
                f"chromium: {path}, playwright importable: {sync_playwright is not None}")
  return path, sync_playwright


def test_human_labels_in_headless_chromium_train_the_run(tmp_path):
  chromium, sync_playwright = _chromium()
  out = tmp_path / "run"
  port = _free_port()
  # One cycle: its labelling round asks 4 queries, then fits the reward model and trains on them.
  args = _human_args(out, port, "--label-timeout", "300")
  args[args.index("--cycles") + 1] = "1"
  args[args.index("--labels") + 1] = "4"
  stdout, stderr = open(tmp_path / "stdout", "w+"), open(tmp_path / "stderr", "w+")
  env = {**os.environ, "PYTHONUNBUFFERED": "1"}
  proc = subprocess.Popen([sys.executable, "-m", "infomax.run", *args], stdout=stdout,
                          stderr=stderr, text=True, env=env)
  keys = {"ArrowLeft": "left", "ArrowRight": "right", "ArrowUp": "tie", "ArrowDown": "cant_tell"}
  answers = {}
  try:
    deadline = time.monotonic() + 600
    url = None
    while url is None:   # the printed URL, with the run's token
      assert proc.poll() is None, (tmp_path / "stderr").read_text()
      assert time.monotonic() < deadline, "the run printed no URL"
      url = re.search(r"(http://127\.0\.0\.1:\d+)/\?token=(\S+)",
                      (tmp_path / "stdout").read_text())
      time.sleep(0.1)
    base, token = url.group(1), url.group(2)
    assert token == (out / "labels" / "token").read_text().strip()
    http = httpx.Client(base_url=base, headers={"X-Label-Token": token}, timeout=30)
    with sync_playwright() as p:
      browser = p.chromium.launch(executable_path=chromium, headless=True,
                                  args=["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"])
      try:
        page = browser.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("response", lambda r: r.status >= 400 and not r.url.endswith("/favicon.ico")
                and errors.append(f"{r.status} {r.url}"))   # (favicons go without the token)
        page.goto(f"{base}/?token={token}")
        for key in keys:   # one query each
          # The page shows the waiting query once the run publishes it (it polls every 2 s).
          page.wait_for_function("() => document.getElementById('left').complete && "
                                 "document.getElementById('left').naturalWidth > 0 && "
                                 "document.getElementById('right').complete && "
                                 "document.getElementById('right').naturalWidth > 0",
                                 timeout=300_000)
          query = http.get("/api/next").json()
          assert query["requested"] == 4 and int(page.text_content("#requested")) == 4
          answered = int(page.text_content("#answered"))
          assert answered == query["answered"] == len(answers)
          query = query["query"]
          for side in ("left", "right"):   # the page's clips are the query's looping GIFs
            src = page.get_attribute(f"#{side}", "src")
            assert src.startswith(query[side] + "?token="), (src, query)
            clip = http.get(query[side])
            assert clip.headers["content-type"] == "image/gif"
            assert _decoded_frames(clip.content) > 1
          # ... and they animate in the browser: what Chromium paints changes over a second.
          shots = set()
          for _ in range(10):
            shots.add(page.locator("#left").screenshot(animations="allow"))
            page.wait_for_timeout(120)
          assert len(shots) > 1, "the left clip does not animate"
          page.keyboard.press(key)
          page.wait_for_function(f"() => document.getElementById('answered').textContent === "
                                 f"'{answered + 1}'", timeout=30_000)
          answers[query["id"]] = keys[key]
        assert not errors, errors
      finally:
        browser.close()
    http.close()
    assert proc.wait(timeout=600) == 0, (tmp_path / "stderr").read_text()
  finally:
    if proc.poll() is None:
      proc.kill()
      proc.wait()
    stdout.close()
    stderr.close()
  assert list(answers.values()) == ["left", "right", "tie", "cant_tell"]
  store = LabelStore(str(out / "labels"))
  assert _rows(store) == sorted(answers.items())
  summary = json.loads((out / "summary.json").read_text())
  assert summary["queries"] == 4 and summary["skipped"] == 1 and summary["labels_kept"] == 3
  rows = [json.loads(line) for line in open(out / "metrics.jsonl")]
  assert [r["cycle"] for r in rows] == [1] and [r["queries"] for r in rows] == [4]
  assert np.isfinite(rows[0]["reward_loss"])   # the reward model fit the browser's labels
