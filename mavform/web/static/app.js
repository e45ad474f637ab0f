// mavform web: draws the frames of mavform/web/view.py (schema mavform.webframe/1) in SVG.
// Live: frames pushed over /ws; replay: a frame per {"seek": t_s} sent on /ws.
// World frame: x = east, y = -north (north up); symbols keep their pixel size.
"use strict";

(function () {
  const NS = "http://www.w3.org/2000/svg";
  const TRAIL_POINTS = 240, TRAIL_SPACING_S = 0.5, EVENTS_KEPT = 200;
  const token = new URLSearchParams(location.hash.slice(1)).get("token") || "";
  const $ = (id) => document.getElementById(id);
  const svg = $("map");
  const layers = {
    grid: $("grid"), rings: $("layer-rings"), trails: $("layer-trails"), slots: $("layer-slots"),
    cpa: $("layer-cpa"), obstacles: $("layer-obstacles"), vehicles: $("layer-vehicles"),
  };
  const stats = { frames: 0, renders: 0, rafTicks: 0, lastRenderMs: 0, renderMsTotal: 0,
                  bytes: 0, lastT: null, lastFrameWall: 0, errors: 0, renderSamples: [] };
  window.mavformStats = stats;
  const state = {
    info: null, mode: null, frame: null, pending: null, selected: null, follow: true,
    view: { cx: 0, cy: 0, mpp: 1 }, fitted: false, trails: new Map(), events: new Map(),
    els: new Map(), commandsEnabled: false, replayT: 0, playing: null, ws: null,
  };
  window.mavform = state;  // for tests and tools (state.frame: the last frame drawn)

  function el(tag, attrs, parent) {
    const e = document.createElementNS(NS, tag);
    for (const k in attrs) e.setAttribute(k, attrs[k]);
    if (parent) parent.appendChild(e);
    return e;
  }
  const X = (east) => east, Y = (north) => -north;
  const fmt = (v, d = 1) => (v === null || v === undefined ? "-" : Number(v).toFixed(d));

  // --- view: pan, zoom, fit, follow -------------------------------------------------
  // The map's size in pixels, read on resize only: reading clientWidth after the DOM
  // changed would force a layout on every frame.
  const size = { w: svg.clientWidth || 800, h: svg.clientHeight || 600 };
  new ResizeObserver(() => {
    size.w = svg.clientWidth || 800; size.h = svg.clientHeight || 600; applyView();
  }).observe(svg);
  function applyView(noRender) {
    const w = size.w, h = size.h, v = state.view;
    svg.setAttribute("viewBox", `${v.cx - (w * v.mpp) / 2} ${v.cy - (h * v.mpp) / 2} ${w * v.mpp} ${h * v.mpp}`);
    drawGrid(w, h);
    if (!noRender) render(true);
  }
  function niceStep(m) {
    const p = Math.pow(10, Math.floor(Math.log10(m)));
    for (const k of [1, 2, 5, 10]) if (k * p >= m) return k * p;
    return 10 * p;
  }
  const gridPath = el("path", { class: "grid-line" }, layers.grid);
  const axisPath = el("path", { class: "grid-axis" }, layers.grid);
  let scaleText = "";
  function drawGrid(w, h) {
    // Two paths (lines, axes) whatever the zoom: cheap to redraw as the view follows the fleet.
    const v = state.view, step = niceStep(v.mpp * 80);
    const x0 = v.cx - (w * v.mpp) / 2, x1 = v.cx + (w * v.mpp) / 2;
    const y0 = v.cy - (h * v.mpp) / 2, y1 = v.cy + (h * v.mpp) / 2;
    const d = [];
    for (let x = Math.ceil(x0 / step) * step; x <= x1; x += step) if (x !== 0) d.push(`M${x} ${y0}V${y1}`);
    for (let y = Math.ceil(y0 / step) * step; y <= y1; y += step) if (y !== 0) d.push(`M${x0} ${y}H${x1}`);
    gridPath.setAttribute("d", d.join(""));
    axisPath.setAttribute("d", `M0 ${y0}V${y1}M${x0} 0H${x1}`);
    const text = `${step >= 1000 ? step / 1000 + " km" : step + " m"}<div class="bar" style="width:${step / v.mpp}px"></div>`;
    if (text !== scaleText) { $("scale").innerHTML = text; scaleText = text; }
  }
  function zoom(factor, px, py) {
    const v = state.view, w = size.w, h = size.h;
    if (px === undefined) { px = w / 2; py = h / 2; }
    const wx = v.cx + (px - w / 2) * v.mpp, wy = v.cy + (py - h / 2) * v.mpp;
    v.mpp = Math.min(Math.max(v.mpp * factor, 0.02), 500);
    v.cx = wx - (px - w / 2) * v.mpp; v.cy = wy - (py - h / 2) * v.mpp;
    applyView();
  }
  function points(frame) {
    const pts = [];
    for (const f of frame.fleets) {
      for (const v of f.vehicles) if (v.north_m !== null) pts.push([X(v.east_m), Y(v.north_m)]);
      // Traffic within 1 km of the fleet is kept in view too.
      for (const o of f.obstacles) {
        const near = f.vehicles.some((v) => v.north_m !== null && Math.hypot(v.north_m - o.north_m, v.east_m - o.east_m) < 1000);
        if (near) pts.push([X(o.east_m), Y(o.north_m)]);
      }
    }
    return pts;
  }
  function fit(frame, keepZoom) {
    const pts = points(frame);
    if (!pts.length) return false;
    let xa = Infinity, xb = -Infinity, ya = Infinity, yb = -Infinity;
    for (const [x, y] of pts) { xa = Math.min(xa, x); xb = Math.max(xb, x); ya = Math.min(ya, y); yb = Math.max(yb, y); }
    const v = state.view;
    v.cx = (xa + xb) / 2; v.cy = (ya + yb) / 2;
    if (!keepZoom) {
      v.mpp = Math.max((xb - xa + 400) / size.w, (yb - ya + 400) / size.h, 0.2);
    }
    return true;
  }
  svg.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    const r = svg.getBoundingClientRect();
    zoom(ev.deltaY > 0 ? 1.2 : 1 / 1.2, ev.clientX - r.left, ev.clientY - r.top);
  }, { passive: false });
  let drag = null;
  svg.addEventListener("pointerdown", (ev) => {
    drag = { x: ev.clientX, y: ev.clientY, cx: state.view.cx, cy: state.view.cy, moved: false };
    svg.setPointerCapture(ev.pointerId);
  });
  svg.addEventListener("pointermove", (ev) => {
    if (!drag) return;
    const dx = ev.clientX - drag.x, dy = ev.clientY - drag.y;
    if (Math.abs(dx) + Math.abs(dy) > 3) { drag.moved = true; svg.classList.add("dragging"); }
    if (!drag.moved) return;
    state.follow = false; $("follow").checked = false;
    state.view.cx = drag.cx - dx * state.view.mpp; state.view.cy = drag.cy - dy * state.view.mpp;
    applyView();
  });
  svg.addEventListener("pointerup", (ev) => {
    svg.classList.remove("dragging");
    if (drag && !drag.moved) {
      const g = ev.target.closest && ev.target.closest("[data-sysid]");
      if (g) select(g.dataset.fleet, Number(g.dataset.sysid));
    }
    drag = null;
  });
  $("zoom-in").onclick = () => zoom(1 / 1.5);
  $("zoom-out").onclick = () => zoom(1.5);
  $("fit").onclick = () => { if (state.frame && fit(state.frame, false)) applyView(); };
  $("follow").onchange = (ev) => { state.follow = ev.target.checked; if (state.follow && state.frame) { fit(state.frame, true); applyView(); } };
  window.addEventListener("resize", () => applyView());

  // --- frames -------------------------------------------------------------------------
  state.take = (frame) => take(frame);  // tools/bench_web.py --page-only feeds frames here
  function take(frame) {
    stats.frames += 1; stats.lastT = frame.t_s; stats.lastFrameWall = performance.now();
    for (const f of frame.fleets) for (const v of f.vehicles) {
      const key = f.fleet + "/" + v.sysid;
      if (v.trail) { state.trails.set(key, { pts: v.trail.slice(-TRAIL_POINTS), t: v.t_s, dirty: true }); continue; }
      if (v.north_m === null) continue;
      let tr = state.trails.get(key);
      if (!tr) { tr = { pts: [], t: -Infinity, dirty: true }; state.trails.set(key, tr); }
      if (v.t_s !== null && v.t_s < tr.t) { tr.pts = []; tr.t = -Infinity; }
      if (v.t_s === null || v.t_s - tr.t >= TRAIL_SPACING_S) {
        tr.pts.push([v.north_m, v.east_m]); tr.t = v.t_s === null ? tr.t : v.t_s; tr.dirty = true;
        if (tr.pts.length > TRAIL_POINTS) tr.pts.shift();
      }
    }
    if (frame.full) state.events.clear();
    for (const e of frame.events) state.events.set(e.fleet + "#" + e.seq, e);
    while (state.events.size > EVENTS_KEPT) state.events.delete(state.events.keys().next().value);
    state.frame = frame;
    state.pending = frame;  // drawn at the next animation frame
    if (!state.fitted && fit(frame, false)) { state.fitted = true; applyView(true); }
    else if (state.follow && fit(frame, true)) applyView(true);
  }

  function ensure(map, key, make) {
    let e = map.get(key);
    if (!e) { e = make(); map.set(key, e); }
    e._seen = true;
    return e;
  }
  function sweep(map) {
    for (const [k, e] of map) {
      if (!e._seen) { (e.root || e).remove(); map.delete(k); } else e._seen = false;
    }
  }
  const els = { vehicles: new Map(), trails: new Map(), cpa: new Map(), obstacles: new Map(), rings: new Map() };
  const slotLinePath = el("path", { class: "slot-err" }, layers.slots);
  const slotMarkPath = el("path", { class: "slot-mark", "data-count": 0 }, layers.slots);

  function vehicleEl(fleet, sysid) {
    const g = el("g", { class: "vehicle", "data-sysid": sysid, "data-fleet": fleet }, layers.vehicles);
    const body = el("path", { d: "M0,-9 L6,7 L0,3 L-6,7 Z" }, g);
    const label = el("text", { x: 8, y: -7 }, g);
    label.textContent = String(sysid);
    return { root: g, body, label };
  }

  function render(force) {
    const frame = state.pending || (force ? state.frame : null);
    if (!frame) return;
    state.pending = null;
    const t0 = performance.now();
    const s = state.view.mpp;  // metres per pixel: symbols are drawn in pixels
    const slotMarks = [], slotLines = [];
    // Labels only where they can be read: few vehicles, or zoomed in (text is costly to paint).
    const nVehicles = frame.fleets.reduce((a, f) => a + f.vehicles.length, 0);
    const labels = nVehicles <= 40 || s < 0.8;
    if (labels !== state.labels) { state.labels = labels; layers.vehicles.classList.toggle("nolabels", !labels); }
    for (const f of frame.fleets) {
      for (const ob of f.obstacles) {
        const key = f.fleet + "/" + ob.ident;
        const o = ensure(els.obstacles, key, () => {
          const g = el("g", { class: "obstacle", "data-ident": ob.ident }, layers.obstacles);
          el("path", { d: "M0,-7 L7,0 L0,7 L-7,0 Z" }, g);
          el("text", { x: 9, y: -6 }, g).textContent = ob.ident;
          return { root: g };
        });
        o.root.setAttribute("transform", `translate(${X(ob.east_m)},${Y(ob.north_m)}) scale(${s})`);
        const r = ensure(els.rings, key, () => ({
          root: el("g", {}, layers.rings),
        }));
        if (!r.min) { r.min = el("circle", { class: "ring-min" }, r.root); r.max = el("circle", { class: "ring-max" }, r.root); }
        for (const [c, d] of [[r.min, f.d_min_m], [r.max, f.d_max_m]]) {
          c.setAttribute("cx", X(ob.east_m)); c.setAttribute("cy", Y(ob.north_m));
          c.setAttribute("r", d || 0); c.style.display = d ? "" : "none";
        }
      }
      for (const v of f.vehicles) {
        const key = f.fleet + "/" + v.sysid;
        const tr = state.trails.get(key);
        const te = ensure(els.trails, key, () => el("polyline", { class: "trail " + v.role }, layers.trails));
        if (tr && tr.dirty) {
          te.setAttribute("points", tr.pts.map((p) => X(p[1]) + "," + Y(p[0])).join(" "));
          tr.dirty = false;
        }
        if (v.north_m === null) continue;
        const ve = ensure(els.vehicles, key, () => vehicleEl(f.fleet, v.sysid));
        ve.root.setAttribute("transform", `translate(${X(v.east_m)},${Y(v.north_m)}) scale(${s})`);
        ve.body.setAttribute("transform", `rotate(${((v.heading_rad || 0) * 180) / Math.PI})`);
        const cls = ["vehicle", v.role];
        if (v.avoiding) cls.push("avoiding");
        if (v.faults.length) cls.push("fault");
        if (!v.link_ok) cls.push("lost");
        if (v.stale) cls.push("stale");
        if (state.selected === key) cls.push("selected");
        const clsText = cls.join(" ");
        if (ve.cls !== clsText) { ve.root.setAttribute("class", clsText); ve.cls = clsText; }
        ve.root.dataset.north = v.north_m; ve.root.dataset.east = v.east_m;
        if (v.slot && v.slot.north_m !== undefined) {
          // Every slot of the frame in one path (marks) and one (error lines): two elements
          // to update per frame instead of two per follower.
          const sx = X(v.slot.east_m), sy = Y(v.slot.north_m), r = 5 * s;
          slotMarks.push(`M${sx - r} ${sy}a${r} ${r} 0 1 0 ${2 * r} 0a${r} ${r} 0 1 0 ${-2 * r} 0`);
          slotLines.push(`M${X(v.control_east_m ?? v.east_m)} ${Y(v.control_north_m ?? v.north_m)}L${sx} ${sy}`);
        }
        if (v.cpa) {
          const ce = ensure(els.cpa, key, () => {
            const g = el("g", {}, layers.cpa);
            return { root: g, a: el("line", { class: "cpa-line" }, g), b: el("line", { class: "cpa-line" }, g),
                     m1: el("circle", { class: "cpa-mark" }, g), m2: el("circle", { class: "cpa-mark" }, g) };
          });
          ce.a.setAttribute("x1", X(v.east_m)); ce.a.setAttribute("y1", Y(v.north_m));
          ce.a.setAttribute("x2", X(v.cpa.east_m)); ce.a.setAttribute("y2", Y(v.cpa.north_m));
          ce.b.setAttribute("x1", X(v.cpa.east_m)); ce.b.setAttribute("y1", Y(v.cpa.north_m));
          ce.b.setAttribute("x2", X(v.cpa.other_east_m)); ce.b.setAttribute("y2", Y(v.cpa.other_north_m));
          for (const [m, n, e] of [[ce.m1, v.cpa.north_m, v.cpa.east_m], [ce.m2, v.cpa.other_north_m, v.cpa.other_east_m]]) {
            m.setAttribute("cx", X(e)); m.setAttribute("cy", Y(n)); m.setAttribute("r", 3 * s);
          }
        }
      }
    }
    slotMarkPath.setAttribute("d", slotMarks.join(""));
    slotMarkPath.dataset.count = slotMarks.length;
    slotLinePath.setAttribute("d", slotLines.join(""));
    for (const m of Object.values(els)) sweep(m);
    $("sim-time").textContent = fmt(frame.t_s, 2);
    schedulePanel(force);
    const dt = performance.now() - t0;
    stats.renders += 1; stats.lastRenderMs = dt; stats.renderMsTotal += dt;
    stats.renderSamples.push(dt);
    if (stats.renderSamples.length > 2000) stats.renderSamples.shift();
  }

  // The side panel (tables, log) is redrawn at most 4 times a second, always with the
  // newest frame: the map is what must keep up with 250 vehicles at 10 Hz.
  const PANEL_PERIOD_MS = 250;
  let panelDue = 0, panelTimer = null;
  function schedulePanel(force) {
    const now = performance.now();
    if (force || now >= panelDue) {
      if (panelTimer) { clearTimeout(panelTimer); panelTimer = null; }
      renderPanel(state.frame); panelDue = now + PANEL_PERIOD_MS;
    } else if (!panelTimer) {
      panelTimer = setTimeout(() => {
        panelTimer = null; renderPanel(state.frame); panelDue = performance.now() + PANEL_PERIOD_MS;
      }, panelDue - now);
    }
  }

  function renderPanel(frame) {
    const holds = frame.fleets.filter((f) => f.hold).map((f) => f.fleet);
    const n = frame.fleets.reduce((a, f) => a + f.vehicles.length, 0);
    $("fleets-summary").textContent = `${frame.fleets.length} fleet(s), ${n} vehicle(s)` + (holds.length ? `  HOLD: ${holds.join(", ")}` : "");
    $("fleets-summary").className = holds.length ? "badge hold" : "";
    const sel = $("cmd-fleet");
    const names = frame.fleets.map((f) => f.fleet);
    if (sel.options.length !== names.length || names.some((x, i) => sel.options[i].value !== x)) {
      const cur = sel.value;
      sel.replaceChildren(...names.map((x) => { const o = document.createElement("option"); o.value = o.textContent = x; return o; }));
      if (names.includes(cur)) sel.value = cur;
    }
    const rows = [];
    let detail = null;
    for (const f of frame.fleets) for (const v of f.vehicles) {
      const key = f.fleet + "/" + v.sysid;
      if (key === state.selected) detail = [f, v];
      if (n > 60 && key !== state.selected && rows.length >= 60) continue;  // the table stays short
      const err = v.e_f_m !== undefined ? `${fmt(v.e_f_m)} / ${fmt(v.e_l_m)}` : "-";
      const avoid = v.avoiding ? (v.against.join(",") || "yes") : (v.cpa ? `cpa ${fmt(v.cpa.d_m, 0)} m` : "-");
      rows.push(`<tr data-key="${key}" data-sysid-row="${v.sysid}" class="${key === state.selected ? "sel" : ""}">` +
        `<td>${v.sysid}</td><td>${v.role}</td><td>${v.mode}</td>` +
        `<td class="${v.link_ok ? "" : "bad"}">${v.link_ok ? "ok" : "LOST"}</td>` +
        `<td class="${v.faults.length ? "bad" : ""}">${v.faults.join("+") || "none"}</td>` +
        `<td>${v.mrac ? "on " + fmt(v.mrac_gain_norm, 2) : "off"}</td><td>${err}</td>` +
        `<td class="${v.avoiding ? "warn" : ""}">${avoid}</td></tr>`);
    }
    document.querySelector("#vehicles tbody").innerHTML = rows.join("");
    if (detail) {
      const [f, v] = detail;
      $("selected").textContent =
        `${f.fleet} vehicle ${v.sysid} (${v.role}), ${v.mode}${v.armed ? ", armed" : ""}\n` +
        `north ${fmt(v.north_m)} m, east ${fmt(v.east_m)} m, alt ${fmt(v.alt_m)} m\n` +
        `v ${fmt(v.speed_mps, 2)} m/s, heading ${fmt((v.heading_rad * 180) / Math.PI)} deg, bank ${fmt((v.bank_rad * 180) / Math.PI)} deg\n` +
        (v.slot ? `slot (d_f, d_l) = (${fmt(v.slot.forward_m, 0)}, ${fmt(v.slot.lateral_m, 0)}) m, error ${fmt(v.error_m)} m\n` : "") +
        (v.v_star_mps !== undefined ? `v* ${fmt(v.v_star_mps, 2)} m/s, v_v ${fmt(v.v_v_mps, 2)} m/s, omega_v ${fmt(v.omega_v_rps, 3)} rad/s\n` : "") +
        `link ${v.link_ok ? "ok" : "LOST"}${v.link_age_s !== null ? ", last " + fmt(v.link_age_s, 2) + " s ago" : ""}, losses ${v.link_losses}\n` +
        `MRAC ${v.mrac ? "on" : "off"}${v.mrac_gain_norm !== null ? ", |gain - nominal| " + fmt(v.mrac_gain_norm, 3) : ""}; faults: ${v.faults.join(", ") || "none"}` +
        (v.cpa ? `\nclosest approach ${fmt(v.cpa.d_m)} m to ${v.cpa.against} in ${fmt(v.cpa.t_s)} s` : "");
    }
    const list = [...state.events.values()].slice(-EVENTS_KEPT).reverse();
    const sig = list.length ? list[0].fleet + list[0].seq + ":" + list.length : "0";
    if (sig !== state.eventsSig) {
      state.eventsSig = sig;
      $("events").innerHTML = list.map((e) =>
        `<li class="${e.kind}">${fmt(e.t_s, 1)} ${e.fleet} ${e.kind}${e.sysid !== null ? " #" + e.sysid : ""}: ${escapeHtml(e.detail)}</li>`).join("");
    }
  }
  const escapeHtml = (s) => s.replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c]));

  function select(fleet, sysid) {
    state.selected = fleet + "/" + sysid;
    $("cmd-sysid").value = sysid;
    $("cmd-fleet").value = fleet;
    const f = state.frame && state.frame.fleets.find((x) => x.fleet === fleet);
    const v = f && f.vehicles.find((x) => x.sysid === sysid);
    if (v && v.slot) { $("cmd-forward").value = v.slot.forward_m; $("cmd-lateral").value = v.slot.lateral_m; }
    render(true);
  }
  document.querySelector("#vehicles tbody").addEventListener("click", (ev) => {
    const tr = ev.target.closest("tr");
    if (tr) { const [fleet, sysid] = tr.dataset.key.split("/"); select(fleet, Number(sysid)); }
  });

  function frameLoop() {
    stats.rafTicks += 1;
    if (state.pending) render(false);
    requestAnimationFrame(frameLoop);
  }
  requestAnimationFrame(frameLoop);

  // --- connection ---------------------------------------------------------------------
  function connect() {
    const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
    state.ws = ws;
    ws.onopen = () => {
      $("link-state").textContent = "connected"; $("link-state").className = "badge ok";
      if (state.mode === "replay") seek(state.replayT);
    };
    ws.onmessage = (ev) => {
      stats.bytes += ev.data.length;
      try {
        const frame = JSON.parse(ev.data);
        if (frame.schema === "mavform.webframe/1") take(frame); else stats.errors += 1;
      } catch (e) { stats.errors += 1; }
    };
    ws.onclose = () => {
      $("link-state").textContent = "disconnected"; $("link-state").className = "badge bad";
      setTimeout(connect, 1000);
    };
  }

  function seek(t) {
    state.replayT = t;
    $("replay-slider").value = t;
    $("replay-time").textContent = `${fmt(t, 1)} / ${fmt(state.info.replay.end_s, 1)} s`;
    if (state.ws && state.ws.readyState === 1) state.ws.send(JSON.stringify({ seek: t }));
  }

  function setupReplay(r) {
    $("replay-bar").hidden = false;
    const s = $("replay-slider");
    s.min = r.start_s; s.max = r.end_s; s.step = Math.max(r.step_s, 0.05);
    state.replayT = r.end_s;
    s.addEventListener("input", () => seek(Number(s.value)));
    $("play").onclick = () => {
      if (state.playing) { clearInterval(state.playing); state.playing = null; $("play").textContent = "play"; return; }
      if (state.replayT >= r.end_s) state.replayT = r.start_s;
      $("play").textContent = "pause";
      state.playing = setInterval(() => {
        const t = Math.min(state.replayT + 0.1 * Number($("speed").value), r.end_s);
        seek(t);
        if (t >= r.end_s) $("play").onclick();
      }, 100);
    };
    $("warnings").innerHTML = r.warnings.map((w) => `<div>${escapeHtml(w)}</div>`).join("");
  }

  function setupCommands(c) {
    state.commandsEnabled = c.enabled;
    const box = $("commands-state");
    box.textContent = c.reason;
    box.className = c.enabled ? "enabled" : "readonly";
    for (const b of document.querySelectorAll("#commands button, #commands input, #commands select")) b.disabled = !c.enabled;
  }

  async function command(kind, fields) {
    const out = $("command-result");
    if (!state.commandsEnabled) { out.textContent = "refused: " + $("commands-state").textContent; out.className = "refused"; return; }
    out.textContent = `${kind}: sent...`; out.className = "";
    try {
      const resp = await fetch("/api/command", {
        method: "POST",
        headers: { "Content-Type": "application/json", "X-Mavform-Token": token },
        body: JSON.stringify({ kind, fleet: $("cmd-fleet").value, ...fields }),
      });
      const r = await resp.json();
      out.textContent = `${kind}: ${r.status}: ${r.detail}`; out.className = r.status;
    } catch (e) { out.textContent = `${kind}: failed: ${e}`; out.className = "failed"; }
  }
  const sysid = () => Number($("cmd-sysid").value);
  $("cmd-hold").onclick = () => command("hold", {});
  $("cmd-resume").onclick = () => command("resume", {});
  $("cmd-slot").onclick = () => command("set_slot", { sysid: sysid(), forward_m: Number($("cmd-forward").value), lateral_m: Number($("cmd-lateral").value) });
  $("cmd-inject").onclick = () => command("inject_fault", { sysid: sysid(), actuator: $("cmd-actuator").value, stuck_deg: Number($("cmd-stuck").value) });
  $("cmd-clear").onclick = () => command("clear_fault", { sysid: sysid(), actuator: $("cmd-actuator").value });

  async function start() {
    try {
      const resp = await fetch("/api/info", { headers: { "X-Mavform-Token": token } });
      state.info = await resp.json();
    } catch (e) { $("mode").textContent = "server unreachable"; setTimeout(start, 1000); return; }
    state.mode = state.info.mode;
    $("mode").textContent = state.mode === "replay" ? "replay" : "live";
    setupCommands(state.info.commands);
    if (state.mode === "replay") setupReplay(state.info.replay);
    applyView();
    connect();
  }
  start();
})();
