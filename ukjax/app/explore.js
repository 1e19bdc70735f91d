// The ukjax sweep explorer (issue 34): slices and reduces the embedded table as ukjax/sweep.py
// does for the static heatmaps (reduce_map, mask_map, flag_map, best_cell), draws with plotly.
(function () {
  "use strict";
  const D = JSON.parse(document.getElementById("ukjax-data").textContent);

  function decode(s, Type) {
    const bin = atob(s);
    const u = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) u[i] = bin.charCodeAt(i);
    return new Type(u.buffer);
  }
  const SHAPE = D.shape, A = SHAPE.length, N = SHAPE.reduce((a, b) => a * b, 1);
  const M = D.metrics.length;
  const VAL = decode(D.values, Float32Array);   // output m of rollout r: VAL[m * N + r]
  const FL = decode(D.flags, Uint8Array);       // bit i: D.flag_names[i]
  const bit = (name) => { const i = D.flag_names.indexOf(name); return i < 0 ? 0 : (1 << i); };
  const DIV = bit("diverged");
  const FLAGGED = D.flagged.reduce((m, f) => m | bit(f), 0);  // chattering, lost
  const STRIDE = SHAPE.map((_, a) => SHAPE.slice(a + 1).reduce((x, y) => x * y, 1));
  const axisIndex = (name) => D.axes.findIndex((a) => a.name === name);
  const metricIndex = (name) => D.metrics.findIndex((m) => m.name === name);
  const OPS = {"<": (a, b) => a < b, "<=": (a, b) => a <= b, ">": (a, b) => a > b, ">=": (a, b) => a >= b};

  // Python's "%.4g"
  function g(v, p) {
    p = p || 4;
    if (v === null || v === undefined || Number.isNaN(v)) return "nan";
    if (!Number.isFinite(v)) return v > 0 ? "inf" : "-inf";
    if (v === 0) return "0";
    const s = v.toExponential(p - 1);
    let [m, ex] = s.split("e");
    const X = parseInt(ex, 10);
    if (X < -4 || X >= p) {
      if (m.indexOf(".") >= 0) m = m.replace(/0+$/, "").replace(/\.$/, "");
      return m + "e" + (X < 0 ? "-" : "+") + String(Math.abs(X)).padStart(2, "0");
    }
    let f = v.toFixed(Math.max(0, p - 1 - X));
    if (f.indexOf(".") >= 0) f = f.replace(/0+$/, "").replace(/\.$/, "");
    return f;
  }
  function extent(vals) {  // [min, max] of the finite values (no spread: any length)
    let lo = Infinity, hi = -Infinity, n = 0;
    for (const v of vals) { if (Number.isFinite(v)) { n++; if (v < lo) lo = v; if (v > hi) hi = v; } }
    return n ? [lo, hi] : null;
  }
  const unitText = (u) => (u && u !== "-" && u !== "1") ? " " + u : "";
  const label = (o) => o.name + " [" + (o.unit || "-") + "]";

  function edges(v, log) {
    if (v.length === 1) return log ? [v[0] / 1.5, v[0] * 1.5] : [v[0] - 0.5, v[0] + 0.5];
    const w = v.map((x) => log ? Math.log(x) : x);
    const mid = [];
    for (let i = 1; i < w.length; i++) mid.push(0.5 * (w[i] + w[i - 1]));
    const e = [w[0] - (mid[0] - w[0])].concat(mid, [w[w.length - 1] + (w[w.length - 1] - mid[mid.length - 1])]);
    return e.map((x) => log ? Math.exp(x) : x);
  }

  // ------------------------------------------------------------ state and controls
  const gridAxes = D.axes.filter((a) => a.grid).map((a) => a.name);
  const xyAxes = D.axes.map((a) => a.name);
  const state = {x: null, y: null, metric: null, reduce: "mean", fixed: {}, mask: null, best: "none",
                 mark: null, preset: null};
  D.axes.forEach((a) => { state.fixed[a.name] = null; });
  const masks = [];
  D.heatmaps.forEach((h) => { if (h.mask && !masks.some((m) => m.text === h.mask.text)) masks.push(h.mask); });

  const el = (tag, attrs, text) => {
    const e = document.createElement(tag);
    Object.entries(attrs || {}).forEach(([k, v]) => e.setAttribute(k, v));
    if (text !== undefined) e.textContent = text;
    return e;
  };
  const controls = document.getElementById("controls");
  function select(id, title, options) {
    controls.appendChild(el("label", {for: id}, title));
    const s = el("select", {id: id});
    options.forEach(([v, t]) => s.appendChild(el("option", {value: v}, t)));
    controls.appendChild(s);
    return s;
  }
  const presetSel = select("preset", "view", D.heatmaps.map((h, i) => [String(i), "[[heatmap]] " + h.name])
    .concat([["custom", "(custom)"]]));
  const metricSel = select("metric", "output", D.metrics.map((m) => [m.name, m.title]));
  const xSel = select("x", "x axis", xyAxes.map((a) => [a, a]));
  const ySel = select("y", "y axis", xyAxes.map((a) => [a, a]));
  const reduceSel = select("reduce", "the other axes, where not fixed", [["min", "min"], ["mean", "mean"], ["max", "max"]]);
  const maskSel = select("mask", "mask (hatched, never best)", [["none", "none"]].concat(masks.map((m, i) => [String(i), m.text])));
  const bestSel = select("best", "best cell", [["none", "none"], ["min", "min"], ["max", "max"]]);
  const axisRows = {};
  D.axes.forEach((a) => {
    const row = el("div", {class: "axis", id: "axis-" + a.name});
    const box = el("input", {type: "checkbox", id: "fix-" + a.name});
    const lab = el("label", {for: "fix-" + a.name}, "");
    lab.appendChild(box);
    lab.appendChild(document.createTextNode(" fix " + label(a) + " at "));
    const val = el("span", {id: "atv-" + a.name}, a.text[0]);
    lab.appendChild(val);
    const rng = el("input", {type: "range", id: "at-" + a.name, min: "0", max: String(a.values.length - 1),
                             step: "1", value: "0"});
    row.appendChild(lab);
    row.appendChild(rng);
    controls.appendChild(row);
    axisRows[a.name] = {row: row, box: box, rng: rng, val: val};
  });
  controls.appendChild(el("div", {class: "note"},
    "Cells: x = every rollout diverged; dot = some diverged (left out); hatched = masked, or a rollout " +
    "chattering or lost (never best); star = best cell; ring = the spec's mark. Values: float32 copies of " +
    "results.nc (which has the full precision)."));

  function toControls() {
    metricSel.value = state.metric; xSel.value = state.x; ySel.value = state.y; reduceSel.value = state.reduce;
    const mi = state.mask ? masks.findIndex((m) => m.text === state.mask.text) : -1;
    maskSel.value = mi < 0 ? "none" : String(mi);
    bestSel.value = state.best;
    presetSel.value = state.preset === null ? "custom" : String(state.preset);
    D.axes.forEach((a) => {
      const r = axisRows[a.name], i = state.fixed[a.name];
      r.row.style.display = (a.name === state.x || a.name === state.y) ? "none" : "";
      r.box.checked = i !== null;
      r.rng.disabled = i === null;
      if (i !== null) r.rng.value = String(i);
      r.val.textContent = a.text[i === null ? Number(r.rng.value) : i];
    });
  }
  function applyPreset(i) {
    const h = D.heatmaps[i];
    Object.assign(state, {x: h.x, y: h.y, metric: h.metric, reduce: h.reduce, mask: h.mask, best: h.best || "none",
                          mark: h.mark ? Object.assign({x_axis: h.x, y_axis: h.y}, h.mark) : null, preset: i});
    D.axes.forEach((a) => { state.fixed[a.name] = (a.name in h.at) ? h.at[a.name] : null; });
  }
  function fromControls(ev) {
    const prev = {x: state.x, y: state.y};
    state.metric = metricSel.value; state.reduce = reduceSel.value; state.best = bestSel.value;
    state.mask = maskSel.value === "none" ? null : masks[Number(maskSel.value)];
    state.x = xSel.value; state.y = ySel.value;
    if (state.x === state.y) {  // swap the two axes
      if (ev && ev.target === xSel) state.y = prev.x; else state.x = prev.y;
    }
    D.axes.forEach((a) => {
      const r = axisRows[a.name];
      state.fixed[a.name] = (r.box.checked && a.name !== state.x && a.name !== state.y) ? Number(r.rng.value) : null;
    });
    state.preset = null;
  }
  function onChange(ev) {
    if (ev.target === presetSel) {
      if (presetSel.value !== "custom") applyPreset(Number(presetSel.value));
      else state.preset = null;
    } else {
      fromControls(ev);
    }
    toControls();
    render();
  }
  controls.addEventListener("change", onChange);
  controls.addEventListener("input", (ev) => { if (ev.target.type === "range") onChange(ev); });

  // ------------------------------------------------------------ slicing and reducing (core: reduce_map)
  function compute() {
    const xi = axisIndex(state.x), yi = axisIndex(state.y);
    const nx = SHAPE[xi], ny = SHAPE[yi], C = nx * ny;
    const fixed = D.axes.map((a) => state.fixed[a.name]);
    const sum = new Float64Array(M * C), mn = new Float64Array(M * C).fill(Infinity);
    const mx = new Float64Array(M * C).fill(-Infinity), cnt = new Int32Array(M * C);
    const ndiv = new Int32Array(C), ntot = new Int32Array(C), nflag = new Int32Array(C);
    const nkind = {};  // rollouts of each flag of D.flagged (not diverged), per cell
    D.flagged.forEach((f) => { nkind[f] = new Int32Array(C); });
    const kbits = D.flagged.map((f) => [f, bit(f)]);
    for (let r = 0; r < N; r++) {
      let ix = 0, iy = 0, ok = true;
      for (let a = 0; a < A; a++) {
        const i = Math.floor(r / STRIDE[a]) % SHAPE[a];
        if (a === xi) ix = i;
        else if (a === yi) iy = i;
        else if (fixed[a] !== null && fixed[a] !== i) { ok = false; break; }
      }
      if (!ok) continue;
      const c = iy * nx + ix, f = FL[r];
      ntot[c]++;
      if (f & DIV) { ndiv[c]++; continue; }
      if (f & FLAGGED) {
        nflag[c]++;
        for (const [name, b] of kbits) if (f & b) nkind[name][c]++;
      }
      for (let m = 0; m < M; m++) {
        const v = VAL[m * N + r];
        if (!Number.isFinite(v)) continue;
        const k = m * C + c;
        sum[k] += v; cnt[k]++;
        if (v < mn[k]) mn[k] = v;
        if (v > mx[k]) mx[k] = v;
      }
    }
    const out = [];
    for (let m = 0; m < M; m++) {
      const o = new Float64Array(C);
      for (let c = 0; c < C; c++) {
        const k = m * C + c;
        o[c] = cnt[k] === 0 ? NaN : state.reduce === "mean" ? sum[k] / cnt[k] : state.reduce === "min" ? mn[k] : mx[k];
      }
      out.push(o);
    }
    const alldiv = new Uint8Array(C), somediv = new Uint8Array(C), flagged = new Uint8Array(C), masked = new Uint8Array(C);
    let mvals = null;
    if (state.mask) mvals = out[metricIndex(state.mask.metric)];
    for (let c = 0; c < C; c++) {
      alldiv[c] = ntot[c] > 0 && ndiv[c] === ntot[c] ? 1 : 0;
      somediv[c] = ndiv[c] > 0 && ndiv[c] < ntot[c] ? 1 : 0;
      flagged[c] = !alldiv[c] && (nflag[c] > 0 || ndiv[c] > 0) ? 1 : 0;
      let mk = 0;
      if (mvals) mk = (Number.isNaN(mvals[c]) || OPS[state.mask.op](mvals[c], state.mask.value)) ? 1 : 0;
      masked[c] = mk || flagged[c] ? 1 : 0;
    }
    const vals = out[metricIndex(state.metric)];
    let best = null;
    if (state.best !== "none") {
      let bv = state.best === "min" ? Infinity : -Infinity;
      for (let c = 0; c < C; c++) {
        const v = vals[c];
        if (!Number.isFinite(v) || masked[c]) continue;
        if (best === null || (state.best === "min" ? v < bv : v > bv)) { best = c; bv = v; }
      }
    }
    // what the flagged cells hold (core.flag_map's text)
    const met = D.flagged.filter((f) => flagged.some((x, c) => x && nkind[f][c] > 0));
    if (flagged.some((x, c) => x && ndiv[c] > 0)) met.push("diverged");
    const flagText = met.length ? met.join(" or ") : null;
    return {nx, ny, xi, yi, out, ndiv, ntot, nflag, alldiv, somediv, flagged, masked, best, vals, flagText};
  }

  // ------------------------------------------------------------ drawing
  const heat = document.getElementById("heat");
  function colour(meta, vals) {
    const ext = extent(vals);
    if (meta.signed && ext) {
      const lim = Math.max(Math.abs(ext[0]), Math.abs(ext[1])) || 1;
      return {log: false, z: (v) => v, opts: {colorscale: "RdBu", zmin: -lim, zmax: lim, zmid: 0}, lo: -lim, hi: lim};
    }
    if (ext) {
      const [lo, hi] = ext;
      if (lo > 0 && (meta.log_colour || hi / lo > 20)) {
        const a = Math.log10(lo), b = Math.log10(hi);
        const ticks = [];
        const step = b - a < 0.8 ? [1, 1.5, 2, 3, 4, 5, 6, 7, 8] : b - a < 1.5 ? [1, 2, 3, 5] : b - a < 3 ? [1, 2, 5] : [1];
        for (let e = Math.floor(a); e <= Math.ceil(b); e++) {
          step.forEach((s) => { const t = Math.log10(s) + e; if (t >= a - 1e-9 && t <= b + 1e-9) ticks.push(t); });
        }
        if (ticks.length < 2) { ticks.length = 0; ticks.push(a, b); }
        return {log: true, z: (v) => Math.log10(v),
                opts: {colorscale: "Viridis", zmin: a, zmax: b === a ? a + 0.01 : b,
                       colorbar: {tickvals: ticks, ticktext: ticks.map((t) => g(Math.pow(10, t), 3))}}, lo: a, hi: b};
      }
      return {log: false, z: (v) => v, opts: {colorscale: "Viridis", zmin: lo, zmax: hi === lo ? lo + 1e-12 : hi}, lo: lo, hi: hi};
    }
    return {log: false, z: (v) => v, opts: {colorscale: "Viridis"}, lo: 0, hi: 1};
  }
  function cellText(R, c, xa, ya) {
    const ix = c % R.nx, iy = Math.floor(c / R.nx);
    const lines = [xa.name + " = " + xa.text[ix] + unitText(xa.unit) + ", " + ya.name + " = " + ya.text[iy] + unitText(ya.unit)];
    const others = D.axes.filter((a) => a.name !== xa.name && a.name !== ya.name);
    const fixedTxt = others.filter((a) => state.fixed[a.name] !== null).map((a) => a.name + " = " + a.text[state.fixed[a.name]]);
    const red = others.filter((a) => state.fixed[a.name] === null).map((a) => a.name);
    if (fixedTxt.length) lines.push(fixedTxt.join(", "));
    if (red.length) lines.push(state.reduce + " over " + red.join(", ") + " (" + R.ntot[c] + " rollouts)");
    if (R.ndiv[c]) lines.push(R.ndiv[c] + " of " + R.ntot[c] + " diverged (left out)");
    if (R.nflag[c]) lines.push(R.nflag[c] + " chattering or lost");
    D.metrics.forEach((m, k) => {
      const v = R.out[k][c];
      lines.push((m.name === state.metric ? "<b>" : "") + m.name + ": " + g(v) + unitText(m.unit) + (m.name === state.metric ? "</b>" : ""));
    });
    return lines.join("<br>");
  }
  function rects(R, xe, ye, which) {
    const xs = [], ys = [];
    for (let c = 0; c < R.nx * R.ny; c++) {
      if (!which(c)) continue;
      const ix = c % R.nx, iy = Math.floor(c / R.nx);
      xs.push(xe[ix], xe[ix + 1], xe[ix + 1], xe[ix], xe[ix], null);
      ys.push(ye[iy], ye[iy], ye[iy + 1], ye[iy + 1], ye[iy], null);
    }
    return {xs, ys};
  }
  let view = null;
  function render() {
    const R = compute();
    const xa = D.axes[R.xi], ya = D.axes[R.yi];
    const meta = D.metrics[metricIndex(state.metric)];
    const xlog = xa.log, ylog = ya.log;
    const xe = edges(xa.values, xlog), ye = edges(ya.values, ylog);
    const col = colour(meta, R.vals);
    const z = [], raw = [], text = [];
    for (let iy = 0; iy < R.ny; iy++) {
      const zr = [], rr = [], tr = [];
      for (let ix = 0; ix < R.nx; ix++) {
        const c = iy * R.nx + ix, v = R.vals[c];
        zr.push(Number.isFinite(v) ? col.z(v) : null);
        rr.push(Number.isFinite(v) ? v : null);
        tr.push(cellText(R, c, xa, ya));
      }
      z.push(zr); raw.push(rr); text.push(tr);
    }
    const cbTitle = label(meta) + (col.log ? " (log scale)" : "");
    const traces = [Object.assign({type: "heatmap", x: xe, y: ye, z: z, customdata: raw, text: text,
                                   hovertemplate: "%{text}<extra></extra>", name: meta.name, showscale: true},
                                  col.opts, {colorbar: Object.assign({title: {text: cbTitle, side: "right"}, exponentformat: "e"},
                                                                     col.opts.colorbar || {})})];
    // hatches: black on light cells, white on dark ones
    const light = (c) => {
      const v = R.vals[c];
      if (!Number.isFinite(v)) return true;
      const t = (col.z(v) - col.lo) / ((col.hi - col.lo) || 1);
      return meta.signed ? Math.abs(t - 0.5) < 0.3 : t > 0.55;
    };
    const maskName = "masked: " + [state.mask ? state.mask.text : null,
                                   R.flagText].filter((s) => s).join("; ");
    [["black", (c) => R.masked[c] && !R.alldiv[c] && light(c)], ["white", (c) => R.masked[c] && !R.alldiv[c] && !light(c)]]
      .forEach(([ink, which], k) => {
        const p = rects(R, xe, ye, which);
        if (!p.xs.length) return;
        traces.push({type: "scatter", mode: "lines", x: p.xs, y: p.ys, fill: "toself", fillcolor: "rgba(0,0,0,0)",
                     fillpattern: {shape: "/", fgcolor: ink, bgcolor: "rgba(0,0,0,0)", size: 7, solidity: 0.15},
                     line: {width: 0}, hoverinfo: "skip", name: maskName, legendgroup: "mask", showlegend: k === 0 ||
                     !traces.some((t) => t.legendgroup === "mask")});
      });
    const pts = (which) => {
      const xs = [], ys = [];
      for (let c = 0; c < R.nx * R.ny; c++) if (which(c)) { xs.push(xa.values[c % R.nx]); ys.push(ya.values[Math.floor(c / R.nx)]); }
      return {xs, ys};
    };
    let p = pts((c) => R.alldiv[c]);
    if (p.xs.length) traces.push({type: "scatter", mode: "markers", x: p.xs, y: p.ys, name: "all rollouts diverged",
                                  marker: {symbol: "x-thin-open", size: 10, color: "black", line: {width: 2, color: "black"}}, hoverinfo: "skip"});
    p = pts((c) => R.somediv[c]);
    if (p.xs.length) traces.push({type: "scatter", mode: "markers", x: p.xs, y: p.ys, name: "some rollouts diverged (excluded)",
                                  marker: {symbol: "circle", size: 4, color: "black"}, hoverinfo: "skip"});
    let sub = "";
    if (R.best !== null) {
      const ix = R.best % R.nx, iy = Math.floor(R.best / R.nx);
      traces.push({type: "scatter", mode: "markers", x: [xa.values[ix]], y: [ya.values[iy]], hoverinfo: "skip",
                   name: "best cell" + (R.masked.some((m) => m) ? " the mask leaves" : ""),
                   marker: {symbol: "star", size: 18, color: "white", line: {width: 1.5, color: "black"}}});
      sub = state.best + " " + g(R.vals[R.best]) + unitText(meta.unit) + " at " + xa.name + " = " + xa.text[ix] + ", " +
            ya.name + " = " + ya.text[iy];
      const h = state.preset === null ? null : D.heatmaps[state.preset];
      if (h && h.moved && h.moved_index && h.moved_index[0] === iy && h.moved_index[1] === ix) sub += "<br>" + h.moved;
    } else if (state.best !== "none") {
      sub = "no cell left by the mask";
    }
    if (state.mark && state.mark.x_axis === xa.name && state.mark.y_axis === ya.name && !xa.indexed && !ya.indexed) {
      traces.push({type: "scatter", mode: "markers", x: [state.mark.x], y: [state.mark.y], name: state.mark.label, hoverinfo: "skip",
                   marker: {symbol: "circle-cross-open", size: 16, color: "#d62728", line: {width: 2.5, color: "#d62728"}}});
    }
    const others = D.axes.filter((a) => a !== xa && a !== ya);
    const how = others.filter((a) => state.fixed[a.name] !== null).map((a) => a.name + " = " + a.text[state.fixed[a.name]]);
    const red = others.filter((a) => state.fixed[a.name] === null).map((a) => a.name);
    if (red.length) how.push(state.reduce + " over " + red.join(", "));
    const axis = (a, e, log) => ({title: {text: label(a)}, type: log ? "log" : "linear",
                                  tickvals: a.values.length <= 16 ? a.values : undefined,
                                  ticktext: a.values.length <= 16 ? a.text : undefined,
                                  range: log ? [Math.log10(e[0]), Math.log10(e[e.length - 1])] : [e[0], e[e.length - 1]],
                                  showgrid: false, zeroline: false});
    const layout = {title: {text: meta.title + (how.length ? "<br><span style='font-size:12px'>" + how.join("; ") + "</span>" : "") +
                            (sub ? "<br><span style='font-size:12px'>" + sub + "</span>" : ""), font: {size: 14}},
                    xaxis: axis(xa, xe, xlog), yaxis: axis(ya, ye, ylog), plot_bgcolor: "#cccccc",
                    margin: {t: 90, l: 70, r: 20, b: 120}, legend: {orientation: "h", y: -0.18}, hovermode: "closest"};
    Plotly.react(heat, traces, layout, {displaylogo: false});
    view = {x: xa.name, y: ya.name, metric: meta.name, reduce: state.reduce, fixed: Object.assign({}, state.fixed),
            values: raw, text: text, best: R.best === null ? null : [Math.floor(R.best / R.nx), R.best % R.nx],
            masked: Array.from(R.masked), log_colour: col.log};
    colourPar(meta);
  }

  // ------------------------------------------------------------ parallel coordinates
  const par = document.getElementById("par");
  const parRows = [];
  for (let r = 0; r < N; r++) if (!(FL[r] & DIV)) parRows.push(r);
  function dimOf(values, name, unit, logAxis) {
    const [lo, hi] = extent(values) || [0, 1];
    const log = logAxis || false;
    if (log && lo > 0) {
      const vals = values.map((v) => Number.isFinite(v) && v > 0 ? Math.log10(v) : Math.log10(lo));
      const ticks = [];
      for (let e = Math.ceil(Math.log10(lo)); e <= Math.floor(Math.log10(hi)); e++) ticks.push(e);
      if (ticks.length < 2) return {label: "log10 " + name + " [" + unit + "]", values: vals};
      return {label: name + " [" + unit + "] (log)", values: vals, tickvals: ticks, ticktext: ticks.map((t) => g(Math.pow(10, t), 3))};
    }
    return {label: name + " [" + unit + "]", values: values.map((v) => Number.isFinite(v) ? v : lo)};
  }
  // the outputs the parallel coordinates show unless "every output" is ticked: the spec's heatmap
  // outputs and the usual ones (fewer axes draw faster)
  const PAR_METRICS = D.heatmaps.map((h) => h.metric).concat(
    ["e_rms", "e_ss_rms", "e_max", "U_rms", "U_peak", "alpha_max", "objective"]);
  function buildPar() {
    const dims = [];
    D.axes.forEach((a, k) => {
      const vals = parRows.map((r) => a.values[Math.floor(r / STRIDE[k]) % SHAPE[k]]);
      dims.push(dimOf(vals, a.name, a.unit || "-", a.log));
    });
    const all = document.getElementById("par-all").checked;
    D.metrics.forEach((m, k) => {
      if (m.signed || !(all || PAR_METRICS.includes(m.name))) return;
      const vals = parRows.map((r) => VAL[k * N + r]);
      const [lo, hi] = extent(vals) || [0, 1];
      dims.push(dimOf(vals, m.name, m.unit || "-", lo > 0 && (m.log_colour || hi / lo > 20)));
    });
    par.style.width = Math.max(900, 75 * dims.length + 200) + "px";
    Plotly.newPlot(par, [{type: "parcoords", dimensions: dims, labelangle: -30, labelside: "top",
                          line: {color: parRows.map(() => 0), colorscale: "Viridis", showscale: true}}],
                   {margin: {t: 110, l: 60, r: 100, b: 30}}, {displaylogo: false});
  }
  function colourPar(meta) {
    if (!par.data) return;
    const k = metricIndex(meta.name);
    const vals = parRows.map((r) => VAL[k * N + r]);
    const [lo, hi] = extent(vals) || [0, 1];
    const log = !meta.signed && lo > 0 && (meta.log_colour || hi / lo > 20);
    const c = vals.map((v) => Number.isFinite(v) ? (log ? Math.log10(v) : v) : (log ? Math.log10(lo) : lo));
    Plotly.restyle(par, {"line.color": [c], "line.colorbar.title.text": (log ? "log10 " : "") + label(meta),
                         "line.colorscale": meta.signed ? "RdBu" : "Viridis", "line.cmid": meta.signed ? 0 : null}, [0]);
  }

  if (D.heatmaps.length) applyPreset(0);
  else {
    state.metric = metricIndex("e_ss_rms") >= 0 ? "e_ss_rms" : D.metrics[0].name;
    state.x = gridAxes[0] || xyAxes[0];
    state.y = (gridAxes[1] || xyAxes.find((a) => a !== state.x)) || state.x;
    state.preset = null;
  }
  if (state.x === state.y) {
    // a sweep of one axis: a strip (the second axis is the sample axis when there is one)
    state.y = xyAxes.find((a) => a !== state.x) || state.x;
  }
  // the parallel coordinates are drawn on request: WebGL, one line per rollout (16384 lines x 23
  // axes take seconds with a GPU, much longer in a software renderer)
  const parButton = document.getElementById("par-draw");
  parButton.addEventListener("click", () => {
    parButton.disabled = true;
    parButton.textContent = "drawing " + parRows.length + " rollouts...";
    document.getElementById("par-all").disabled = true;
    setTimeout(() => {
      buildPar();
      colourPar(D.metrics[metricIndex(state.metric)]);
      parButton.style.display = "none";
    }, 0);
  });
  toControls();
  render();
  window.ukjaxExplorer = {data: D, state: state, view: () => view, ready: true};
})();
