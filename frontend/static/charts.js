/* Small SVG charts for the dashboard (no library, works offline): scatter with error bars, a line,
 * and a proportion with its interval. Each returns an <svg> element. */
"use strict";
(function () {
  const NS = "http://www.w3.org/2000/svg";
  const H = 170, M = {l: 42, r: 10, t: 8, b: 30};
  let W = 260;  // set per chart (wide charts keep their fonts small)

  function el(name, attrs, text) {
    const e = document.createElementNS(NS, name);
    for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
    if (text !== undefined) e.textContent = text;
    return e;
  }

  function ticks(lo, hi, n) {
    if (!(hi > lo)) { const d = Math.abs(lo) * 0.1 || 1; lo -= d; hi += d; }
    const raw = (hi - lo) / n, mag = Math.pow(10, Math.floor(Math.log10(raw)));
    const step = [1, 2, 2.5, 5, 10].map((m) => m * mag).find((s) => s >= raw) || raw;
    const out = [];
    for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(+v.toFixed(10));
    return {lo, hi, ticks: out, step};
  }

  function fmt(v, step) {
    const d = step >= 1 ? 0 : Math.min(3, Math.ceil(-Math.log10(step)));
    return v.toFixed(d).replace("-", "−");
  }

  function frame(xr, yr, xlabel, ylabel, opts) {
    opts = opts || {};
    const svg = el("svg", {viewBox: `0 0 ${W} ${H}`, role: "img"});
    const X = (v) => M.l + (v - xr.lo) / (xr.hi - xr.lo) * (W - M.l - M.r);
    const Y = (v) => H - M.b - (v - yr.lo) / (yr.hi - yr.lo) * (H - M.t - M.b);
    for (const t of yr.ticks) {
      svg.appendChild(el("line", {x1: M.l, x2: W - M.r, y1: Y(t), y2: Y(t), stroke: "#edf0f4"}));
      svg.appendChild(el("text", {x: M.l - 4, y: Y(t) + 3, "text-anchor": "end", "font-size": 9, fill: "#5f6b7a"}, fmt(t, yr.step)));
    }
    for (const t of xr.ticks) {
      svg.appendChild(el("text", {x: X(t), y: H - M.b + 12, "text-anchor": "middle", "font-size": 9, fill: "#5f6b7a"},
        opts.xfmt ? opts.xfmt(t) : fmt(t, xr.step)));
    }
    svg.appendChild(el("line", {x1: M.l, x2: W - M.r, y1: H - M.b, y2: H - M.b, stroke: "#9aa5b1"}));
    svg.appendChild(el("line", {x1: M.l, x2: M.l, y1: M.t, y2: H - M.b, stroke: "#9aa5b1"}));
    svg.appendChild(el("text", {x: (M.l + W - M.r) / 2, y: H - 4, "text-anchor": "middle", "font-size": 10, fill: "#1f2933"}, xlabel));
    if (ylabel) svg.appendChild(el("text", {x: 10, y: (M.t + H - M.b) / 2, "text-anchor": "middle", "font-size": 10, fill: "#1f2933",
      transform: `rotate(-90 10 ${(M.t + H - M.b) / 2})`}, ylabel));
    return {svg, X, Y};
  }

  function range(vals, pad) {
    let lo = Math.min(...vals), hi = Math.max(...vals);
    const d = (hi - lo) * (pad || 0.05); return [lo - d, hi + d];
  }

  /** points: [{x, y, err, hi, title}] */
  function scatter({points, xlabel, ylabel, xdomain, width}) {
    W = width || 260;
    const xs = points.map((p) => p.x), ys = points.flatMap((p) => [p.y - (p.err || 0), p.y + (p.err || 0)]);
    const [xl, xh] = xdomain || range(xs);
    const [yl, yh] = range(ys);
    const xr = ticks(xl, xh, 4), yr = ticks(yl, yh, 4);
    xr.lo = Math.min(xr.lo, xr.ticks[0]); xr.hi = Math.max(xr.hi, xr.ticks[xr.ticks.length - 1]);
    yr.lo = Math.min(yr.lo, yr.ticks[0]); yr.hi = Math.max(yr.hi, yr.ticks[yr.ticks.length - 1]);
    const {svg, X, Y} = frame(xr, yr, xlabel, ylabel);
    const ordered = points.slice().sort((a, b) => (a.hi ? 1 : 0) - (b.hi ? 1 : 0));
    for (const p of ordered) {
      const c = p.hi ? "#dc2626" : "#2563eb";
      if (p.err) svg.appendChild(el("line", {x1: X(p.x), x2: X(p.x), y1: Y(p.y - p.err), y2: Y(p.y + p.err), stroke: c, "stroke-opacity": p.hi ? 0.9 : 0.25}));
      const dot = el("circle", {cx: X(p.x), cy: Y(p.y), r: p.hi ? 4 : 2.6, fill: c, "fill-opacity": p.hi ? 1 : 0.65});
      if (p.title) dot.appendChild(el("title", {}, p.title));
      svg.appendChild(dot);
    }
    return svg;
  }

  function line({xs, ys, xlabel, ylabel, width}) {
    W = width || 260;
    const xr = ticks(Math.min(...xs) - 0.5, Math.max(...xs) + 0.5, Math.min(6, xs.length + 1));
    const [yl, yh] = range(ys, 0.15);
    const yr = ticks(yl, yh, 4);
    yr.lo = Math.min(yr.lo, yr.ticks[0]); yr.hi = Math.max(yr.hi, yr.ticks[yr.ticks.length - 1]);
    xr.ticks = xr.ticks.filter((t) => Number.isInteger(t) && t >= Math.min(...xs) && t <= Math.max(...xs));
    const {svg, X, Y} = frame(xr, yr, xlabel, ylabel, {xfmt: (t) => String(t)});
    svg.appendChild(el("polyline", {points: xs.map((x, i) => `${X(x)},${Y(ys[i])}`).join(" "), fill: "none", stroke: "#2563eb", "stroke-width": 2}));
    xs.forEach((x, i) => {
      const d = el("circle", {cx: X(x), cy: Y(ys[i]), r: 3, fill: "#2563eb"});
      d.appendChild(el("title", {}, `iteration ${x}: μ = ${ys[i].toFixed(3)}`));
      svg.appendChild(d);
    });
    return svg;
  }

  function proportion({k, n, lo, hi, width}) {
    W = width || 260;
    const svg = el("svg", {viewBox: `0 0 ${W} 110`, role: "img"});
    const X = (v) => 20 + v * (W - 40);
    svg.appendChild(el("line", {x1: X(0), x2: X(1), y1: 60, y2: 60, stroke: "#9aa5b1"}));
    for (const t of [0, 0.25, 0.5, 0.75, 1]) {
      svg.appendChild(el("line", {x1: X(t), x2: X(t), y1: 56, y2: 64, stroke: "#9aa5b1"}));
      svg.appendChild(el("text", {x: X(t), y: 78, "text-anchor": "middle", "font-size": 9, fill: "#5f6b7a"}, `${Math.round(t * 100)}%`));
    }
    svg.appendChild(el("line", {x1: X(0.5), x2: X(0.5), y1: 30, y2: 64, stroke: "#9aa5b1", "stroke-dasharray": "3 3"}));
    if (n > 0) {
      svg.appendChild(el("rect", {x: X(lo), y: 52, width: Math.max(1, X(hi) - X(lo)), height: 16, rx: 3, fill: "#2563eb", "fill-opacity": 0.2}));
      svg.appendChild(el("circle", {cx: X(k / n), cy: 60, r: 5, fill: "#2563eb"}));
      svg.appendChild(el("text", {x: W / 2, y: 22, "text-anchor": "middle", "font-size": 13, "font-weight": 600, fill: "#1f2933"},
        `${k} of ${n} (${Math.round(100 * k / n)}%), 95% CI ${Math.round(lo * 100)}–${Math.round(hi * 100)}%`));
    } else {
      svg.appendChild(el("text", {x: W / 2, y: 22, "text-anchor": "middle", "font-size": 12, fill: "#5f6b7a"}, "no validation votes yet"));
    }
    svg.appendChild(el("text", {x: W / 2, y: 100, "text-anchor": "middle", "font-size": 9, fill: "#5f6b7a"}, "share of judgements preferring w_best"));
    return svg;
  }

  window.prefnavCharts = {scatter, line, proportion};
})();
