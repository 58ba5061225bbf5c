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

from .animate import frame_indices, view_boxes

__all__ = ["viewer_data", "viewer_html"]


def viewer_data(result, max_frames: int = 600) -> dict:
    """The JSON-ready data the page plays: sampled frames, roles, target, view boxes.

    Examples
    --------
    >>> from polyformation.sim.simulation import run_scenario
    >>> d = viewer_data(run_scenario("triangle-7"), max_frames=10)
    >>> len(d["t"]), len(d["pos"][0]), d["roles"][:3]
    (10, 14, ['anchor', 'robot', 'vertex'])
    """
    ring = result.ring
    idx = frame_indices(result.time, max_frames)
    pos = result.positions[idx]
    target = result.target()
    boxes = view_boxes(pos, target)
    roles = np.where(ring.is_vertex, "vertex", "robot").astype(object)
    roles[ring.anchor] = "anchor"
    vertex_of = {s: j for j, s in enumerate(ring.vertices)}
    info = []
    for i in range(ring.n):
        if i in vertex_of:
            j = vertex_of[i]
            chain = (j - 1) % ring.m
            text = (f"vertex robot s_{j}" + (" (anchor, never moves)" if j == 0 else "")
                    + f"; estimates chain {chain} ({int(ring.chain_sizes[chain])} robots)")
        else:
            chain = max(c for c in range(ring.m)
                        if (i - ring.vertices[c]) % ring.n < ring.chain_sizes[c])
            text = f"robot in chain {chain} (s_{chain} = {ring.vertices[chain]} to " \
                   f"s_{(chain + 1) % ring.m} = {ring.vertices[(chain + 1) % ring.m]})"
        info.append(text)
    summary = result.summary()
    return {
        "name": result.scenario.name or "scenario",
        "n": ring.n,
        "roles": roles.tolist(),
        "info": info,
        "t": np.round(result.time[idx], 4).tolist(),
        "phase": [str(p) for p in result.phase[idx]],
        "pos": np.round(pos, 4).reshape(len(idx), -1).tolist(),
        "box": np.round(boxes, 4).tolist(),
        "target": np.round(target, 6).tolist(),
        "summary": {k: summary[k] for k in ("robots", "estimation_steps",
                                             "formation_converged_time", "final_vertex_error")},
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
<span style="color:#2ca02c">- - target polygon</span><span>hover a robot for its index and role</span></div>
<div id="tip"></div>
<script id="data" type="application/json">__DATA__</script>
<script>
"use strict";
const D = JSON.parse(document.getElementById("data").textContent);
const cv = document.getElementById("cv"), ctx = cv.getContext("2d");
const scrub = document.getElementById("scrub"), playBtn = document.getElementById("play");
const speedSel = document.getElementById("speed"), status = document.getElementById("status");
const tip = document.getElementById("tip");
const N = D.t.length;
scrub.max = String(N - 1);
let frame = 0, playing = false, last = null, acc = 0;
const FPS = 30;
function toScreen(i, x, y) {
  const b = D.box[i], s = Math.min(cv.width, cv.height) / (2 * b[2]);
  return [cv.width / 2 + (x - b[0]) * s, cv.height / 2 - (y - b[1]) * s];
}
function robot(i, k) { const p = D.pos[i]; return [p[2 * k], p[2 * k + 1]]; }
function draw() {
  const i = frame;
  ctx.clearRect(0, 0, cv.width, cv.height);
  ctx.setLineDash([6, 4]); ctx.strokeStyle = "#2ca02c"; ctx.lineWidth = 1.5; ctx.beginPath();
  D.target.forEach((p, j) => { const s = toScreen(i, p[0], p[1]);
    if (j === 0) ctx.moveTo(s[0], s[1]); else ctx.lineTo(s[0], s[1]); });
  ctx.closePath(); ctx.stroke(); ctx.setLineDash([]);
  ctx.strokeStyle = "#999"; ctx.lineWidth = 1; ctx.beginPath();
  for (let k = 0; k <= D.n; k++) { const q = robot(i, k % D.n), s = toScreen(i, q[0], q[1]);
    if (k === 0) ctx.moveTo(s[0], s[1]); else ctx.lineTo(s[0], s[1]); }
  ctx.stroke();
  for (let k = 0; k < D.n; k++) {
    const q = robot(i, k), s = toScreen(i, q[0], q[1]), role = D.roles[k];
    ctx.beginPath();
    if (role === "robot") { ctx.fillStyle = "#1f77b4"; ctx.arc(s[0], s[1], 3, 0, 2 * Math.PI); }
    else { ctx.fillStyle = role === "anchor" ? "#000" : "#d62728"; ctx.arc(s[0], s[1], 6, 0, 2 * Math.PI); }
    ctx.fill();
  }
  const b = D.box[i];
  status.textContent = "t = " + D.t[i].toFixed(1) + " s  |  " + D.phase[i] + " phase  |  frame " +
    (i + 1) + "/" + N + "  |  view " + (2 * b[2]).toPrecision(3) + " m wide";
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
playBtn.addEventListener("click", () => setPlaying(!playing));
scrub.addEventListener("input", () => { frame = parseInt(scrub.value, 10); draw(); });
cv.addEventListener("mousemove", (ev) => {
  const r = cv.getBoundingClientRect(), mx = ev.clientX - r.left, my = ev.clientY - r.top;
  let best = -1, bd = 100;
  for (let k = 0; k < D.n; k++) { const q = robot(frame, k), s = toScreen(frame, q[0], q[1]);
    const d = (s[0] - mx) ** 2 + (s[1] - my) ** 2; if (d < bd) { bd = d; best = k; } }
  if (best < 0) { tip.style.display = "none"; return; }
  tip.textContent = "robot " + best + ": " + D.info[best];
  tip.style.left = (ev.pageX + 12) + "px"; tip.style.top = (ev.pageY + 12) + "px";
  tip.style.display = "block";
});
cv.addEventListener("mouseleave", () => { tip.style.display = "none"; });
window.polyview = { frame: () => frame, frames: N, playing: () => playing,
  screen: (k) => { const q = robot(frame, k); return toScreen(frame, q[0], q[1]); } };
draw();
</script></body></html>
"""


def viewer_html(result, max_frames: int = 600) -> str:
    """The self-contained viewer page for a run.

    Examples
    --------
    >>> from polyformation.sim.simulation import run_scenario
    >>> "window.polyview" in viewer_html(run_scenario("triangle-7"), max_frames=20)
    True
    """
    data = json.dumps(viewer_data(result, max_frames), separators=(",", ":"))
    data = data.replace("</", "<\\/")
    name = (result.scenario.name or "scenario").replace("<", "&lt;")
    return _PAGE.replace("__NAME__", name).replace("__DATA__", data)
