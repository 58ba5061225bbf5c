"""``polyform view RUN_DIR``: one self-contained HTML file to play a run in a browser.

No network, no CDN: the data and the script are inside the page. Play, pause, a scrubber, a
speed selector, the time and phase, and hovering a robot shows its index and role.

Examples
--------
>>> from polyformation.sim.simulation import run_scenario
>>> page = viewer_html(run_scenario("triangle-7"), max_frames=50)
>>> page.startswith("<!DOCTYPE html>") and "http" not in page
True
"""

from __future__ import annotations

import json

import numpy as np

from .animate import frame_indices, last_seen, result_name, view_boxes

__all__ = ["ring_roles", "viewer_data", "viewer_html", "live_viewer_html"]


def ring_roles(order, vertices, capacity: int) -> tuple[list, list]:
    """Each robot's role (``anchor``, ``vertex``, ``robot``, or ``out`` when not in the ring)
    and the text its tooltip shows, for a ring given by its order and vertex robots (ids).

    Examples
    --------
    >>> roles, info = ring_roles([0, 1, 2, 4], [1, 4], 5)
    >>> roles
    ['robot', 'anchor', 'robot', 'out', 'vertex']
    >>> info[0]
    'robot in chain 1 (s_1 = 4 to s_0 = 1)'
    """
    order, vertices = [int(r) for r in order], [int(v) for v in vertices]
    m, n = len(vertices), len(order)
    place = {r: p for p, r in enumerate(order)}
    starts = [place[v] for v in vertices]
    sizes = [(starts[(c + 1) % m] - starts[c]) % n or n for c in range(m)]
    roles, info = ["out"] * capacity, [""] * capacity
    for p, r in enumerate(order):
        chain = max((c for c in range(m) if (p - starts[c]) % n < sizes[c]), default=0)
        if r in vertices:
            j = vertices.index(r)
            roles[r] = "anchor" if j == 0 else "vertex"
            before = (j - 1) % m
            info[r] = (f"vertex robot s_{j}" + (" (anchor, never moves)" if j == 0 else "")
                       + f"; estimates chain {before} ({sizes[before]} robots)")
        else:
            roles[r] = "robot"
            info[r] = (f"robot in chain {chain} (s_{chain} = {vertices[chain]} to "
                       f"s_{(chain + 1) % m} = {vertices[(chain + 1) % m]})")
    return roles, info


def _frames_of(result, idx):
    """Per sampled frame: positions of every id (NaN if never in the ring yet), the ring's
    order and vertex robots, the target polygon, and which robots are gone."""
    if hasattr(result, "frame_ring"):  # a mission: the ring may change
        held, gone = last_seen(result.positions[:, 0])
        rings = [result.frame_ring(k) for k in idx]
        return (held[idx], [(r["order"], r["vertices"]) for r in rings],
                [result.frame_target(k) for k in idx], gone[idx])
    ring = result.ring
    pos = result.positions[idx]
    target = result.target()
    return (pos, [(list(range(ring.n)), list(ring.vertices))] * len(idx), [target] * len(idx),
            np.zeros(pos.shape[:2], dtype=bool))


def _dedup(items):
    """Distinct items in order of first appearance, and each item's index among them."""
    keys, out, at = {}, [], []
    for it in items:
        key = json.dumps(it)
        if key not in keys:
            keys[key] = len(out)
            out.append(it)
        at.append(keys[key])
    return out, at


def viewer_data(result, max_frames: int = 600) -> dict:
    """The JSON-ready data the page plays: sampled frames, rings and roles, target, view boxes.
    A mission's rings change as robots leave and join: each frame names its ring and target,
    and a robot that left stays where it was last seen, marked as gone.

    Examples
    --------
    >>> from polyformation.sim.simulation import run_scenario
    >>> d = viewer_data(run_scenario("triangle-7"), max_frames=10)
    >>> len(d["t"]), len(d["pos"][0]), d["roles"][:3]
    (10, 14, ['anchor', 'robot', 'vertex'])
    """
    idx = frame_indices(result.time, max_frames)
    pos, rings, targets, gone = _frames_of(result, idx)
    cap = pos.shape[1]
    boxes = view_boxes(pos, targets[-1])
    ring_list, ring_of = _dedup([[list(map(int, o)), list(map(int, v))] for o, v in rings])
    target_list, target_of = _dedup([np.round(t, 6).tolist() for t in targets])
    ring_data = []
    for order, verts in ring_list:
        roles, info = ring_roles(order, verts, cap)
        ring_data.append({"order": order, "roles": roles, "info": info})
    flat = np.round(pos, 4).reshape(len(idx), -1)
    summary = result.summary()
    return {
        "name": result_name(result),
        "n": cap,
        "roles": ring_data[ring_of[-1]]["roles"],
        "info": ring_data[ring_of[-1]]["info"],
        "rings": ring_data,
        "ring_of": ring_of,
        "targets": target_list,
        "target_of": target_of,
        "gone": [np.flatnonzero(g).tolist() for g in gone],
        "t": np.round(result.time[idx], 4).tolist(),
        "phase": [str(p) for p in result.phase[idx]],
        "pos": [[None if not np.isfinite(x) else float(x) for x in row] for row in flat],
        "box": np.round(boxes, 4).tolist(),
        "target": target_list[target_of[-1]],
        "summary": {k: summary.get(k) for k in ("robots", "estimation_steps",
                                                 "formation_converged_time",
                                                 "final_vertex_error")},
    }


_PAGE = r"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>polyform view: __NAME__</title>
<style>
body { font-family: -apple-system, Segoe UI, Helvetica, Arial, sans-serif; margin: 1em; color: #222; }
#bar { display: flex; gap: 0.8em; align-items: center; margin: 0.5em 0; flex-wrap: wrap; }
#scrub { width: 420px; }
canvas { border: 1px solid #ccc; background: #fff; }
#tip { position: absolute; pointer-events: none; background: #222; color: #fff; font-size: 12px;
       padding: 3px 6px; border-radius: 3px; display: none; }
#status { font-variant-numeric: tabular-nums; }
.legend span { margin-right: 1em; }
</style></head><body>
<h2 style="margin:0">__NAME__</h2>
<div id="bar">
  <button id="play">Play</button>
  <input id="scrub" type="range" min="0" value="0" step="1">
  <label>speed <select id="speed">
    <option value="0.25">0.25x</option><option value="0.5">0.5x</option>
    <option value="1" selected>1x</option><option value="2">2x</option>
    <option value="4">4x</option><option value="8">8x</option></select></label>
  <span id="status"></span>
</div>
<canvas id="cv" width="760" height="620"></canvas>
<div class="legend"><span style="color:#1f77b4">&#9679; robot</span>
<span style="color:#d62728">&#9679; vertex robot</span><span>&#9679; anchor s_0 (black)</span>
<span style="color:#2ca02c">- - target polygon</span><span style="color:#7f7f7f">&#10005; left the ring</span><span>hover a robot for its index and role</span></div>
<div id="tip"></div>
<script id="data" type="application/json">__DATA__</script>
<script>
"use strict";
const D = JSON.parse(document.getElementById("data").textContent);
const cv = document.getElementById("cv"), ctx = cv.getContext("2d");
const scrub = document.getElementById("scrub"), playBtn = document.getElementById("play");
const speedSel = document.getElementById("speed"), status = document.getElementById("status");
const tip = document.getElementById("tip");
let N = D.t.length;
scrub.max = String(Math.max(0, N - 1));
let frame = 0, playing = false, last = null, acc = 0;
const live = D.live ? { url: D.live, connected: false, ended: false } : null;
const FPS = 30;
function toScreen(i, x, y) {
  const b = D.box[i], s = Math.min(cv.width, cv.height) / (2 * b[2]);
  return [cv.width / 2 + (x - b[0]) * s, cv.height / 2 - (y - b[1]) * s];
}
function robot(i, k) { const p = D.pos[i]; return [p[2 * k], p[2 * k + 1]]; }
function ringAt(i) { return D.rings[D.ring_of[i]]; }
function draw() {
  ctx.clearRect(0, 0, cv.width, cv.height);
  if (N === 0) { status.textContent = live.ended ? "live: " + live.url + " sent no frame" :
    "live: waiting for " + live.url; return; }
  const i = frame, R = ringAt(i), T = D.targets[D.target_of[i]];
  ctx.setLineDash([6, 4]); ctx.strokeStyle = "#2ca02c"; ctx.lineWidth = 1.5; ctx.beginPath();
  T.forEach((p, j) => { const s = toScreen(i, p[0], p[1]);
    if (j === 0) ctx.moveTo(s[0], s[1]); else ctx.lineTo(s[0], s[1]); });
  ctx.closePath(); ctx.stroke(); ctx.setLineDash([]);
  ctx.strokeStyle = "#999"; ctx.lineWidth = 1; ctx.beginPath();
  const L = R.order.length;
  for (let p = 0; p <= L; p++) { const q = robot(i, R.order[p % L]), s = toScreen(i, q[0], q[1]);
    if (q[0] === null) continue;
    if (p === 0) ctx.moveTo(s[0], s[1]); else ctx.lineTo(s[0], s[1]); }
  ctx.stroke();
  for (const k of R.order) {
    const q = robot(i, k), s = toScreen(i, q[0], q[1]), role = R.roles[k];
    if (q[0] === null) continue;
    ctx.beginPath();
    if (role === "robot") { ctx.fillStyle = "#1f77b4"; ctx.arc(s[0], s[1], 3, 0, 2 * Math.PI); }
    else { ctx.fillStyle = role === "anchor" ? "#000" : "#d62728"; ctx.arc(s[0], s[1], 6, 0, 2 * Math.PI); }
    ctx.fill();
  }
  ctx.strokeStyle = "#7f7f7f"; ctx.lineWidth = 2;
  for (const k of D.gone[i]) {  // a robot that left: a grey cross where it was last seen
    const q = robot(i, k), s = toScreen(i, q[0], q[1]);
    ctx.beginPath(); ctx.moveTo(s[0] - 5, s[1] - 5); ctx.lineTo(s[0] + 5, s[1] + 5);
    ctx.moveTo(s[0] + 5, s[1] - 5); ctx.lineTo(s[0] - 5, s[1] + 5); ctx.stroke();
  }
  const b = D.box[i];
  status.textContent = (live ? (live.ended ? "live (ended)  |  " : "live  |  ") : "") +
    "t = " + D.t[i].toFixed(1) + " s  |  " + D.phase[i] + " phase  |  " +
    L + " robots in the ring  |  frame " + (i + 1) + "/" + N + "  |  view " +
    (2 * b[2]).toPrecision(3) + " m wide";
  scrub.value = String(i);
}
function tick(ts) {
  if (!playing) { last = null; return; }
  if (last !== null) {
    acc += (ts - last) / 1000 * FPS * parseFloat(speedSel.value);
    const steps = Math.floor(acc);
    if (steps > 0) { acc -= steps; frame = Math.min(N - 1, frame + steps); draw(); }
    if (frame >= N - 1) { setPlaying(false); }
  }
  last = ts;
  if (playing) requestAnimationFrame(tick);
}
function setPlaying(p) {
  playing = p; playBtn.textContent = p ? "Pause" : "Play";
  if (p) { if (frame >= N - 1) frame = 0; last = null; requestAnimationFrame(tick); }
}
// --- live: frames from a running system over Foxglove's WebSocket protocol
function cloud(b) {  // a foxglove.PointCloud (protobuf): each point's x, y and whether grey
  let i = 0, data = null, stride = 28;
  const varint = () => { let x = 0, s = 0, c; do { c = b[i++]; x += (c & 127) * 2 ** s; s += 7; }
    while (c & 128); return x; };
  while (i < b.length) {
    const key = varint(), f = Math.floor(key / 8), w = key % 8;
    if (w === 0) varint();
    else if (w === 1) i += 8;
    else if (w === 5) { if (f === 4) stride = new DataView(b.buffer, b.byteOffset + i, 4).getUint32(0, true); i += 4; }
    else if (w === 2) { const len = varint(); if (f === 6) data = b.subarray(i, i + len); i += len; }
    else break;
  }
  const pos = [], grey = [];
  if (data === null) return { pos, grey };
  const dv = new DataView(data.buffer, data.byteOffset, data.byteLength);
  for (let o = 0; o + stride <= data.byteLength; o += stride) {
    const x = dv.getFloat64(o, true), y = dv.getFloat64(o + 8, true), ok = !isNaN(x) && !isNaN(y);
    pos.push(ok ? x : null, ok ? y : null);
    if (ok && data[o + 24] === data[o + 25] && data[o + 25] === data[o + 26]) grey.push(pos.length / 2 - 1);
  }
  return { pos, grey };
}
let seen = null, waiting = null;
function grow(pos, T) {  // the view box: every robot and the target seen so far
  seen = seen || [Infinity, -Infinity, Infinity, -Infinity];
  const add = (x, y) => { if (x === null) return; seen[0] = Math.min(seen[0], x);
    seen[1] = Math.max(seen[1], x); seen[2] = Math.min(seen[2], y); seen[3] = Math.max(seen[3], y); };
  for (let k = 0; k < pos.length; k += 2) add(pos[k], pos[k + 1]);
  T.forEach((p) => add(p[0], p[1]));
  return [(seen[0] + seen[1]) / 2, (seen[2] + seen[3]) / 2,
          Math.max(seen[1] - seen[0], seen[3] - seen[2], 0.1) / 2 * 1.08];
}
function addFrame(t, c) {
  if (D.rings.length === 0) { waiting = [t, c]; return; }  // (its ring comes first)
  const follow = N === 0 || frame === N - 1;
  D.t.push(t); D.pos.push(c.pos); D.gone.push(c.grey); D.phase.push(D.phase[N - 1] || "");
  D.ring_of.push(D.rings.length - 1); D.target_of.push(D.targets.length - 1);
  D.box.push(grow(c.pos, D.targets[D.targets.length - 1]));
  N += 1; scrub.max = String(N - 1);
  if (follow && !playing) { frame = N - 1; draw(); }
}
function connect() {
  const ws = new WebSocket(live.url, ["foxglove.sdk.v1"]);
  ws.binaryType = "arraybuffer";
  const subs = {}, want = ["/ring", "/robots", "/formation"];
  ws.onopen = () => { live.connected = true; draw(); };
  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") {
      const msg = JSON.parse(ev.data);
      if (msg.op !== "advertise") return;
      const add = [];
      for (const c of msg.channels) if (want.includes(c.topic)) {
        const id = Object.keys(subs).length + 1; subs[id] = c.topic; add.push({ id: id, channelId: c.id }); }
      if (add.length) ws.send(JSON.stringify({ op: "subscribe", subscriptions: add }));
      return;
    }
    const v = new DataView(ev.data);
    if (v.getUint8(0) !== 1) return;
    const topic = subs[v.getUint32(1, true)], t = Number(v.getBigUint64(5, true)) / 1e9;
    const body = new Uint8Array(ev.data, 13);
    if (topic === "/ring") {
      const r = JSON.parse(new TextDecoder().decode(body));
      D.rings.push({ order: r.order, roles: r.roles, info: r.info }); D.targets.push(r.target);
      if (waiting) { const w = waiting; waiting = null; addFrame(w[0], w[1]); }
    } else if (topic === "/robots") addFrame(t, cloud(body));
    else if (topic === "/formation" && N > 0) {
      const f = JSON.parse(new TextDecoder().decode(body));
      D.phase[N - 1] = f.phase;
      if (f.target) {  // (the target moved: it holds from this frame on)
        D.targets.push(f.target); D.target_of[N - 1] = D.targets.length - 1;
        D.box[N - 1] = grow(D.pos[N - 1], f.target); }
      if (frame === N - 1) draw(); }
  };
  ws.onclose = () => { live.connected = false; live.ended = true; draw(); };
}
playBtn.addEventListener("click", () => setPlaying(!playing));
scrub.addEventListener("input", () => { frame = parseInt(scrub.value, 10); draw(); });
cv.addEventListener("mousemove", (ev) => {
  const r = cv.getBoundingClientRect(), mx = ev.clientX - r.left, my = ev.clientY - r.top;
  let best = -1, bd = 100;
  const R = ringAt(frame);
  if (N === 0) return;
  for (const k of R.order.concat(D.gone[frame])) {
    const q = robot(frame, k), s = toScreen(frame, q[0], q[1]);
    if (q[0] === null) continue;
    const d = (s[0] - mx) ** 2 + (s[1] - my) ** 2; if (d < bd) { bd = d; best = k; } }
  if (best < 0) { tip.style.display = "none"; return; }
  tip.textContent = "robot " + best + ": " + (R.roles[best] === "out" ?
    "left the ring (shown where it was last seen)" : R.info[best]);
  tip.style.left = (ev.pageX + 12) + "px"; tip.style.top = (ev.pageY + 12) + "px";
  tip.style.display = "block";
});
cv.addEventListener("mouseleave", () => { tip.style.display = "none"; });
window.polyview = { frame: () => frame, get frames() { return N; }, playing: () => playing,
  screen: (k) => { const q = robot(frame, k); return toScreen(frame, q[0], q[1]); },
  position: (k) => robot(frame, k), time: () => D.t[frame],
  live: () => live && { connected: live.connected, ended: live.ended } };
draw();
if (live) connect();
</script></body></html>
"""


def live_viewer_html(url: str, name: str = "live") -> str:
    """The viewer page playing a running system as it goes: it connects to ``url``
    (``ws://HOST:PORT``, a live view's Foxglove WebSocket server: ``polyform run/swarm/fly
    --live``) and adds each frame as it arrives (``/ring``, ``/robots``, ``/formation``);
    the scrubber goes back over what has come so far, and the page follows the newest frame
    while it is at the end.

    Examples
    --------
    >>> page = live_viewer_html("ws://127.0.0.1:8765")
    >>> '"live":"ws://127.0.0.1:8765"' in page and "foxglove.sdk.v1" in page
    True
    """
    d = {"name": name, "live": url, "n": 0, "t": [], "phase": [], "pos": [], "rings": [],
         "ring_of": [], "targets": [], "target_of": [], "gone": [], "box": []}
    return _page(d)


def _page(d: dict) -> str:
    data = json.dumps(d, separators=(",", ":")).replace("</", "<\\/")
    name = d["name"].replace("&", "&amp;").replace("<", "&lt;")
    return _PAGE.replace("__NAME__", name).replace("__DATA__", data)


def viewer_html(result, max_frames: int = 600) -> str:
    """The self-contained viewer page for a run.

    Examples
    --------
    >>> from polyformation.sim.simulation import run_scenario
    >>> "window.polyview" in viewer_html(run_scenario("triangle-7"), max_frames=20)
    True
    """
    return _page(viewer_data(result, max_frames))
