"""A rotatable, zoomable 3D view of one session, inside the HTML report (issue 25 §6).

The static Fig. 6 is a fixed camera on a cube that the data fill a small part of. This view draws
the same scene on a ``<canvas>``: the probe axes kept for the figure (the segment from the wrist
centre to the tip), the fulcrum A with its 95 % uncertainty ellipsoid (the covariance allowing
for serially correlated residuals; for independent noise when that one is unknown), the moving
fulcrum's tracked path and, for a simulated session, the true one. A drag turns it, the wheel
(or a pinch, or ``+``/``-`` on the focused view) zooms about A, the arrow keys turn it, a
double-click puts it back.

It needs no network and no library: the scene is a small JSON document in the canvas's
``data-scene`` attribute (coordinates relative to A, 0.1 mm), and one inline script of about a
hundred lines (:data:`VIEW3D_SCRIPT`, once per page) draws every ``canvas.view3d`` with an
orthographic projection, z up. The view's state is in ``data-view`` ("yaw pitch zoom", for the
browser test). Without JavaScript the canvas stays blank and Fig. 6 is still there.
"""

from __future__ import annotations

import html
import json
from typing import Any

import numpy as np
import numpy.typing as npt

from fulcrum_analysis._text import printable
from fulcrum_analysis.report.figures import subsample_indices
from fulcrum_analysis.report.patient import PatientResult

__all__ = ["ELLIPSOID_SCALE", "scene", "view3d_html", "view3d_script_tag"]

#: Radius of the 95 % ellipsoid of a 3D normal in standard deviations: sqrt(chi2(3).ppf(0.95)).
ELLIPSOID_SCALE = 2.7954834829151074

_MAX_LINES = 60
_MAX_PATH = 300


def _rounded(points: npt.ArrayLike) -> list[Any]:
    a = np.round(np.asarray(points, dtype=np.float64), 1)
    a[a == 0] = 0.0  # no "-0.0"
    out: list[Any] = a.tolist()
    return out


def _finite_cov(cov: npt.NDArray[np.float64] | None) -> npt.NDArray[np.float64] | None:
    if cov is None:
        return None
    c = np.asarray(cov, dtype=np.float64).reshape(3, 3)
    return c if np.all(np.isfinite(c)) else None


def scene(r: PatientResult, *, max_lines: int = _MAX_LINES) -> dict[str, Any] | None:
    """The JSON scene of one session's 3D view, every point relative to A (mm), or ``None``
    when there is nothing to draw (no probe axis kept, A not finite).

    Keys: ``lines`` (``[x0, y0, z0, x1, y1, z1]``: wrist centre to tip), ``ellipsoid`` (the
    three semi-axes of the 95 % ellipsoid of A, mm, or absent), ``ellipsoid_of`` (which
    covariance), ``tracked`` and ``truth`` (paths, if any), ``radius`` (the distance from A of
    the farthest point drawn), ``n_lines`` and ``n_samples``.
    """
    a = np.asarray(r.fulcrum_mm, dtype=np.float64).reshape(3)
    w = np.asarray(r.lines_wrist_mm, dtype=np.float64).reshape(-1, 3)
    if w.shape[0] == 0 or not np.all(np.isfinite(a)):
        return None
    u = np.asarray(r.lines_axis, dtype=np.float64).reshape(-1, 3)
    length = np.broadcast_to(np.asarray(r.lines_length_mm, dtype=np.float64), (w.shape[0],))
    idx = subsample_indices(w.shape[0], max_lines)
    tips = w[idx] + length[idx, None] * u[idx]
    segments = np.concatenate([w[idx] - a, tips - a], axis=1)
    segments = segments[np.all(np.isfinite(segments), axis=1)]
    out: dict[str, Any] = {
        "lines": _rounded(segments),
        "n_lines": int(segments.shape[0]),
        "n_samples": int(r.n_samples),
    }
    drawn = [segments.reshape(-1, 3)]
    for key, of in (("serial", r.fulcrum_cov_serial_mm2), ("independent", r.fulcrum_cov_mm2)):
        cov = _finite_cov(of)
        if cov is not None:
            values, vectors = np.linalg.eigh(0.5 * (cov + cov.T))
            axes = (vectors * (ELLIPSOID_SCALE * np.sqrt(np.clip(values, 0.0, None)))).T
            out["ellipsoid"] = _rounded(axes)
            out["ellipsoid_of"] = key
            break
    for key, trajectory in (("tracked", r.tracked), ("truth", r.truth)):
        if trajectory is None:
            continue
        path = np.asarray(trajectory.fulcrum_mm, dtype=np.float64).reshape(-1, 3)
        path = path[np.all(np.isfinite(path), axis=1)]
        if path.shape[0] >= 2:
            path = path[subsample_indices(path.shape[0], _MAX_PATH)] - a
            out[key] = _rounded(path)
            drawn.append(path)
    points = np.concatenate(drawn)
    radius = float(np.max(np.linalg.norm(points, axis=1))) if points.size else 1.0
    out["radius"] = round(max(radius, 1.0), 1)
    return out


def view3d_html(r: PatientResult, label: str) -> str:
    """The ``<canvas>`` of one session's 3D view with its caption ("" when :func:`scene` is
    ``None``). ``label`` names the session in the canvas's accessible name (it is escaped)."""
    s = scene(r)
    if s is None:
        return ""
    data = html.escape(json.dumps(s, separators=(",", ":"), allow_nan=False), quote=True)
    parts = [
        '<span style="color:#888">grey: probe axes, wrist centre to tip '
        f"({s['n_lines']} of {s['n_samples']} samples)</span>",
        '<span style="color:#d62728">red: A</span>',
    ]
    if "ellipsoid" in s:
        of = (
            "serially correlated residuals"
            if s["ellipsoid_of"] == "serial"
            else "independent noise: a lower bound"
        )
        parts.append(f'<span style="color:#ff7f0e">orange: the 95 % ellipsoid of A ({of})</span>')
    if "tracked" in s:
        parts.append('<span style="color:#1f77b4">blue: the moving fulcrum, tracked</span>')
    if "truth" in s:
        parts.append("dashed: the true fulcrum (simulation)")
    name = html.escape(
        printable(f"3D view of {label}: probe axes, A and the moving fulcrum"), quote=True
    )
    return (
        '<div class="view3d-box">'
        f'<canvas class="view3d" tabindex="0" role="img" aria-label="{name}" '
        f'data-scene="{data}"></canvas>'
        '<p class="caption">3D view (x, y, z of the robot base, mm; z up): drag to turn, wheel '
        "or pinch to zoom about A, double-click to reset. "
        f"{'; '.join(parts)}.</p></div>"
    )


#: The view's CSS (the canvas keeps a 4:3 box at any width; a drag on it does not scroll).
VIEW3D_CSS = """
.view3d-box { margin: 1rem 0; }
canvas.view3d { display: block; width: 100%; max-width: 760px; aspect-ratio: 4 / 3;
                border: 1px solid #eee; background: #fff; touch-action: none; cursor: grab; }
.view3d-box p.caption { font-size: 0.85rem; color: #555; margin: 0.2rem 0; }
"""

#: The one inline script of the page: draws and drives every ``canvas.view3d``.
VIEW3D_SCRIPT = r"""
(function () {
  "use strict";
  function circle(e, i, j) {
    var out = [];
    for (var k = 0; k <= 48; k++) {
      var t = 2 * Math.PI * k / 48, c = Math.cos(t), s = Math.sin(t);
      out.push([c * e[i][0] + s * e[j][0], c * e[i][1] + s * e[j][1], c * e[i][2] + s * e[j][2]]);
    }
    return out;
  }
  function start(cv) {
    var s = JSON.parse(cv.getAttribute("data-scene"));
    var home = {yaw: -0.7, pitch: 0.35}, ext = [1, 1];
    var v = {yaw: home.yaw, pitch: home.pitch, zoom: 1};
    var ctx = cv.getContext("2d"), ptr = {};
    var rings = s.ellipsoid ? [circle(s.ellipsoid, 0, 1), circle(s.ellipsoid, 1, 2),
                               circle(s.ellipsoid, 0, 2)] : [];
    function draw() {
      var d = window.devicePixelRatio || 1, w = cv.clientWidth, h = cv.clientHeight;
      if (!w || !h) return;
      if (cv.width !== Math.round(w * d)) { cv.width = Math.round(w * d); }
      if (cv.height !== Math.round(h * d)) { cv.height = Math.round(h * d); }
      ctx.setTransform(d, 0, 0, d, 0, 0);
      ctx.clearRect(0, 0, w, h);
      var cy = Math.cos(v.yaw), sy = Math.sin(v.yaw), cp = Math.cos(v.pitch),
          sp = Math.sin(v.pitch), k = v.zoom * 0.46 * Math.min(w / ext[0], h / ext[1]);
      function p(q) {
        var x = cy * q[0] - sy * q[1], y = sy * q[0] + cy * q[1];
        return [w / 2 + k * x, h / 2 - k * (cp * q[2] + sp * y)];
      }
      function path(pts, color, width, dash) {
        ctx.beginPath();
        pts.forEach(function (q, i) {
          var a = p(q);
          if (i) ctx.lineTo(a[0], a[1]); else ctx.moveTo(a[0], a[1]);
        });
        ctx.strokeStyle = color; ctx.lineWidth = width; ctx.setLineDash(dash || []); ctx.stroke();
      }
      ctx.lineCap = "round";
      s.lines.forEach(function (l) {
        path([l.slice(0, 3), l.slice(3)], "rgba(110,110,110,0.45)", 1);
      });
      if (s.truth) path(s.truth, "#555", 1.2, [5, 4]);
      if (s.tracked) path(s.tracked, "#1f77b4", 2);
      rings.forEach(function (r) { path(r, "#ff7f0e", 1.6); });
      var a = p([0, 0, 0]);
      ctx.beginPath(); ctx.arc(a[0], a[1], 4.5, 0, 2 * Math.PI);
      ctx.fillStyle = "#d62728"; ctx.fill();
      ctx.font = "12px system-ui, sans-serif"; ctx.setLineDash([]);
      [["x", [1, 0, 0]], ["y", [0, 1, 0]], ["z", [0, 0, 1]]].forEach(function (e) {
        var x = cy * e[1][0] - sy * e[1][1], y = sy * e[1][0] + cy * e[1][1];
        var ex = 34 + 24 * x, ey = h - 34 - 24 * (cp * e[1][2] + sp * y);
        ctx.beginPath(); ctx.moveTo(34, h - 34); ctx.lineTo(ex, ey);
        ctx.strokeStyle = "#333"; ctx.lineWidth = 1.2; ctx.stroke();
        ctx.fillStyle = "#333"; ctx.fillText(e[0], ex + 3, ey + 4);
      });
      var bar = Math.pow(10, Math.floor(Math.log10(60 / k)));
      ctx.fillRect(w - 16 - bar * k, h - 18, bar * k, 2);
      ctx.textAlign = "right"; ctx.fillText(bar + " mm", w - 16, h - 24); ctx.textAlign = "left";
      cv.setAttribute("data-view", [v.yaw, v.pitch, v.zoom]
        .map(function (x) { return x.toFixed(3); }).join(" "));
    }
    function turn(dx, dy) {
      v.yaw += dx * 0.01;
      v.pitch = Math.max(-1.55, Math.min(1.55, v.pitch + dy * 0.01));
      draw();
    }
    function zoom(f) { v.zoom = Math.max(0.2, Math.min(60, v.zoom * f)); draw(); }
    function spread() {
      var q = Object.keys(ptr).map(function (id) { return ptr[id]; });
      return q.length === 2 ? Math.hypot(q[0][0] - q[1][0], q[0][1] - q[1][1]) : 0;
    }
    cv.addEventListener("pointerdown", function (e) {
      cv.setPointerCapture(e.pointerId); ptr[e.pointerId] = [e.clientX, e.clientY];
    });
    cv.addEventListener("pointermove", function (e) {
      var last = ptr[e.pointerId];
      if (!last) return;
      var before = spread();
      ptr[e.pointerId] = [e.clientX, e.clientY];
      if (before) zoom(spread() / before); else turn(e.clientX - last[0], e.clientY - last[1]);
    });
    function up(e) { delete ptr[e.pointerId]; }
    cv.addEventListener("pointerup", up);
    cv.addEventListener("pointercancel", up);
    cv.addEventListener("wheel", function (e) {
      e.preventDefault(); zoom(Math.exp(-e.deltaY * 0.002));
    }, {passive: false});
    cv.addEventListener("dblclick", function () {
      v = {yaw: home.yaw, pitch: home.pitch, zoom: 1}; draw();
    });
    cv.addEventListener("keydown", function (e) {
      var keys = {ArrowLeft: [-10, 0], ArrowRight: [10, 0], ArrowUp: [0, -10], ArrowDown: [0, 10]};
      if (keys[e.key]) { turn(keys[e.key][0], keys[e.key][1]); e.preventDefault(); }
      else if (e.key === "+" || e.key === "=") zoom(1.25);
      else if (e.key === "-") zoom(0.8);
    });
    (function fit() {  // zoom 1 fits the scene as first seen, A in the middle
      var cy = Math.cos(home.yaw), sy = Math.sin(home.yaw), cp = Math.cos(home.pitch),
          sp = Math.sin(home.pitch), pts = [];
      s.lines.forEach(function (l) { pts.push(l.slice(0, 3), l.slice(3)); });
      pts.concat(s.tracked || [], s.truth || []).forEach(function (q) {
        var x = cy * q[0] - sy * q[1], y = sy * q[0] + cy * q[1];
        ext[0] = Math.max(ext[0], Math.abs(x));
        ext[1] = Math.max(ext[1], Math.abs(cp * q[2] + sp * y));
      });
    })();
    if (window.ResizeObserver) new ResizeObserver(draw).observe(cv);
    draw();
  }
  function all() { document.querySelectorAll("canvas.view3d").forEach(start); }
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", all);
  else all();
})();
"""


def view3d_script_tag() -> str:
    """The page's one ``<script>`` element (:data:`VIEW3D_SCRIPT`)."""
    if "</" in VIEW3D_SCRIPT:  # pragma: no cover - a guard on the constant above
        raise AssertionError("the 3D view's script must not close its own element")
    return f"<script>{VIEW3D_SCRIPT}</script>"
