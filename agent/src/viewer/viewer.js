// The scene-llm viewer: plain JavaScript over the data files the `view` command writes. Data
// arrives by <script src> (window.SCENE_LLM_DATA), which works from file:// where fetch does not.
"use strict";
(function () {
  const DATA = (window.SCENE_LLM_DATA = window.SCENE_LLM_DATA || {});
  const app = document.getElementById("app");
  const crumb = document.getElementById("crumb");
  const el = (tag, attrs, ...kids) => {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (k === "class") e.className = v;
      else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
      else e.setAttribute(k, v);
    }
    for (const k of kids) e.append(k instanceof Node ? k : document.createTextNode(String(k)));
    return e;
  };
  const pct = (x) => (100 * x).toFixed(1);
  const pad = (k) => String(k).padStart(4, "0");

  function parseHash() {
    const out = {};
    for (const part of location.hash.replace(/^#/, "").split("&")) {
      const [k, v] = part.split("=");
      if (k) out[decodeURIComponent(k)] = decodeURIComponent(v || "");
    }
    return out;
  }

  // --- the run index ---------------------------------------------------------------------
  const indexState = { sort: "task", desc: false, success: "all", type: "all", end: "all", text: "" };

  function showIndex() {
    crumb.textContent = "";
    const index = DATA.index || { title: "", episodes: [] };
    document.title = index.title || "scene-llm viewer";
    const rows = index.episodes;
    const types = [...new Set(rows.map((r) => r.task_type))].sort();
    const ends = [...new Set(rows.map((r) => r.ended_because))].sort();
    const select = (key, options) => {
      const s = el("select", { id: "filter-" + key, onchange: (e) => { indexState[key] = e.target.value; draw(); } },
        el("option", { value: "all" }, "all"), ...options.map((o) => el("option", { value: o }, o)));
      s.value = indexState[key];
      return s;
    };
    const search = el("input", { id: "filter-text", type: "search", placeholder: "task or goal contains…",
      oninput: (e) => { indexState.text = e.target.value.toLowerCase(); draw(); } });
    search.value = indexState.text;
    const filters = el("div", { id: "filters" },
      el("label", {}, "success ", select("success", ["succeeded", "failed"])),
      el("label", {}, "task type ", select("type", types)),
      el("label", {}, "ended because ", select("end", ends)), search);
    const summary = el("div", { id: "summary" });
    const table = el("table", { id: "episodes" });
    app.replaceChildren(el("h1", {}, index.title || "Episodes"), filters, summary, table);

    function draw() {
      const st = indexState;
      const shown = rows.filter((r) =>
        (st.success === "all" || (st.success === "succeeded") === r.success) &&
        (st.type === "all" || r.task_type === st.type) &&
        (st.end === "all" || r.ended_because === st.end) &&
        (!st.text || r.task.toLowerCase().includes(st.text) || r.goal.toLowerCase().includes(st.text)));
      // SR and GC per task type over what is shown.
      const by = {};
      for (const r of shown) {
        const b = (by[r.task_type] = by[r.task_type] || { n: 0, s: 0, met: 0, total: 0 });
        b.n++; b.s += r.success ? 1 : 0; b.met += r.goal_conditions_met; b.total += r.goal_conditions_total;
      }
      const all = Object.values(by).reduce((a, b) => ({ n: a.n + b.n, s: a.s + b.s, met: a.met + b.met, total: a.total + b.total }),
        { n: 0, s: 0, met: 0, total: 0 });
      const typeRow = (name, b) => el("tr", {}, el("td", {}, name), el("td", {}, b.n),
        el("td", {}, pct(b.s / Math.max(b.n, 1))), el("td", {}, pct(b.met / Math.max(b.total, 1))));
      summary.replaceChildren(el("table", { id: "per-type" },
        el("tr", {}, el("th", {}, "task type"), el("th", {}, "episodes"), el("th", {}, "SR"), el("th", {}, "GC")),
        ...Object.keys(by).sort().map((t) => typeRow(t, by[t])), typeRow("all shown", all)));
      const key = st.sort;
      shown.sort((a, b) => {
        const x = a[key], y = b[key];
        const c = typeof x === "string" ? x.localeCompare(y) : (x > y) - (x < y);
        return st.desc ? -c : c;
      });
      const cols = [["task", "episode"], ["task_type", "type"], ["success", "success"],
        ["goal_conditions_met", "GC"], ["path_len_agent", "path / expert"], ["ended_because", "ended because"], ["goal", "goal"]];
      const head = el("tr", {}, ...cols.map(([k, label]) => el("th", {
        onclick: () => { st.desc = st.sort === k ? !st.desc : false; st.sort = k; draw(); },
      }, label + (st.sort === k ? (st.desc ? " ▼" : " ▲") : ""))));
      // Thousands of rows: build them off-document, then attach once.
      const frag = document.createDocumentFragment();
      for (const r of shown) {
        const name = r.logged ? el("a", { href: "#episode=" + encodeURIComponent(r.id) }, r.task + " #" + r.repeat_idx)
          : el("span", { title: "no log: run eval with --logs" }, r.task + " #" + r.repeat_idx);
        frag.append(el("tr", {}, el("td", {}, name), el("td", {}, r.task_type),
          el("td", { class: r.success ? "ok" : "bad" }, r.success ? "yes" : "no"),
          el("td", {}, r.goal_conditions_met + "/" + r.goal_conditions_total),
          el("td", {}, r.path_len_agent + " / " + r.path_len_expert), el("td", {}, r.ended_because), el("td", {}, r.goal)));
      }
      table.replaceChildren(head, frag);
      summary.prepend(el("p", { id: "shown" }, shown.length + " of " + rows.length + " episodes"));
    }
    draw();
  }

  // --- one episode -------------------------------------------------------------------------
  let player = null;

  function loadEpisode(id, then) {
    const key = "episode:" + id;
    if (DATA[key]) return then(DATA[key]);
    const s = el("script", { src: "episodes/" + encodeURIComponent(id) + ".js" });
    s.onload = () => (DATA[key] ? then(DATA[key]) : fail("episodes/" + id + ".js holds no episode " + id));
    s.onerror = () => fail("no episode " + id + " in this viewer (episodes/" + id + ".js is missing)");
    document.head.append(s);
  }

  function fail(message) {
    app.replaceChildren(el("p", { id: "status", class: "bad" }, message));
  }

  function showEpisode(ep, step) {
    if (player) clearInterval(player);
    player = null;
    crumb.textContent = "› " + ep.task + " #" + ep.repeat_idx;
    document.title = ep.goal + " — scene-llm viewer";
    const r = ep.result;
    const n = ep.steps.length; // frames 0..n
    const header = el("section", { id: "episode-header" },
      el("h1", { id: "goal" }, ep.goal),
      el("div", { class: "facts" },
        el("span", { id: "success", class: r.success ? "ok" : "bad" }, r.success ? "succeeded" : "failed"),
        el("span", { id: "gc" }, "goal conditions " + r.goal_conditions_met + "/" + r.goal_conditions_total),
        el("span", { id: "path" }, "path " + r.path_len_agent + " steps (expert " + r.path_len_expert + ")"),
        el("span", { id: "ended" }, "ended: " + r.ended_because),
        el("span", {}, "planner: " + ep.planner),
        ep.gif ? el("a", { id: "gif", href: "gifs/" + encodeURIComponent(ep.id) + ".gif", download: ep.id + ".gif" }, "GIF") : ""),
      ep.mismatches.length ? el("p", { class: "bad" }, "re-execution differed from the log: " + ep.mismatches.join("; ")) : "");
    const slider = el("input", { id: "slider", type: "range", min: 0, max: n, value: 0 });
    const counter = el("span", { id: "step-counter" });
    const playButton = el("button", { id: "play", title: "play / pause (space)" }, "▶");
    const controls = el("div", { id: "controls" },
      el("button", { id: "first", title: "first", onclick: () => go(0) }, "«"),
      el("button", { id: "prev", title: "previous (←)", onclick: () => go(cur - 1) }, "‹"),
      playButton,
      el("button", { id: "next", title: "next (→)", onclick: () => go(cur + 1) }, "›"),
      el("button", { id: "last", title: "last", onclick: () => go(n) }, "»"),
      slider, counter);
    const img = (id, label) => {
      const i = el("img", { id, alt: label });
      return [i, el("div", { class: "panel" }, i, el("span", { class: "label" }, label))];
    };
    const [rgb, rgbPanel] = img("rgb", "RGB");
    const mask = el("img", { id: "mask", class: "overlay", alt: "" });
    rgbPanel.insertBefore(mask, rgbPanel.lastChild);
    const [depth, depthPanel] = img("depth", "depth");
    const [seg, segPanel] = img("seg", "instances");
    const map = el("canvas", { id: "map", width: 600, height: 600 });
    const mapPanel = el("div", { class: "panel" }, map, el("span", { class: "label" }, "map"));
    const legend = el("p", { id: "legend" }, "Map: floor cells (green), seen so far (grey), path (red), agent (white arrow); " +
      "the task's object (amber), destination (blue), movable receptacle (violet), lamp (yellow). " +
      "Amber on the RGB frame: the object of this step's interaction.");
    const plan = el("ol", { id: "plan" });
    const text = el("div", { id: "text" });
    app.replaceChildren(header, controls,
      el("div", { id: "layout" }, el("div", {}, el("div", { id: "panels" }, rgbPanel, depthPanel, segPanel, mapPanel), legend),
        el("div", { id: "side" }, el("h2", {}, "High-level plan"), plan, text)));

    // The plan, each high-level step with its low-level actions under it.
    const stepItems = [];
    const planItems = ep.plan.map((p, i) => {
      const actions = el("ul", {});
      for (let k = p.first; k < p.first + p.count; k++) {
        const s = ep.steps[k];
        const li = el("li", { class: s.failure ? "failed" : "", onclick: (e) => { e.stopPropagation(); go(k); } },
          k + ": " + s.action + (s.object ? " " + s.object : "") + (s.failure ? " ✗ " + s.failure : ""));
        stepItems[k] = li;
        actions.append(li);
      }
      // A step after a failed one comes from re-planning.
      const replanned = i > 0 && !!ep.plan[i - 1].failure;
      const li = el("li", { class: p.failure ? "failed" : "", onclick: () => go(p.first) },
        replanned ? el("span", { class: "replanned", title: "planned again after the failure above" }, "↻ ") : "",
        el("span", { class: "hl", "data-reason": p.failure || "" }, p.step), actions);
      plan.append(li);
      return li;
    });

    let cur = 0;
    function go(k) {
      cur = Math.max(0, Math.min(n, k | 0));
      slider.value = cur;
      const s = ep.steps[cur];
      counter.textContent = "step " + cur + " / " + n;
      const base = "frames/" + encodeURIComponent(ep.id) + "/";
      rgb.src = base + "rgb_" + pad(cur) + ".png";
      depth.src = base + "depth_" + pad(cur) + ".png";
      seg.src = base + "seg_" + pad(cur) + ".png";
      if (s && s.mask) { mask.src = base + "mask_" + pad(cur) + ".png"; mask.style.display = ""; }
      else { mask.removeAttribute("src"); mask.style.display = "none"; }
      planItems.forEach((li, i) => li.classList.toggle("current", !!s && s.plan === i));
      stepItems.forEach((li, i) => li && li.classList.toggle("current", i === cur));
      if (s && stepItems[cur]) stepItems[cur].scrollIntoView({ block: "nearest" });
      text.replaceChildren(
        el("div", {}, el("b", {}, "I saw"), s ? s.saw || "— (this planner reads no description)" : "(the episode's end)"),
        el("div", {}, el("b", {}, "step"), s ? ep.plan[s.plan].step : "—"),
        el("div", {}, el("b", {}, "action"), s ? s.action + (s.object ? " " + s.object : "") : "—"),
        el("div", { class: s && s.failure ? "bad" : "" }, el("b", {}, "result"),
          s ? (s.failure ? "failed: " + s.failure : "ok") : (r.success ? "succeeded" : "failed") + ": " + r.ended_because));
      drawMap(map, ep, cur);
      const h = "#episode=" + encodeURIComponent(ep.id) + "&step=" + cur;
      if (location.hash !== h) history.replaceState(null, "", h);
    }
    slider.oninput = () => go(+slider.value);
    playButton.onclick = () => {
      if (player) { clearInterval(player); player = null; playButton.textContent = "▶"; return; }
      if (cur >= n) go(0);
      playButton.textContent = "||";
      player = setInterval(() => { if (cur >= n) playButton.onclick(); else go(cur + 1); }, 250);
    };
    document.onkeydown = (e) => {
      if (e.target.tagName === "INPUT" && e.target.type !== "range") return;
      if (e.key === "ArrowLeft") { go(cur - 1); e.preventDefault(); }
      else if (e.key === "ArrowRight") { go(cur + 1); e.preventDefault(); }
      else if (e.key === " ") { playButton.onclick(); e.preventDefault(); }
    };
    go(step);
  }

  // The floor plan's cells, what has been seen so far, the goal's objects, the path and pose.
  function drawMap(canvas, ep, cur) {
    const ctx = canvas.getContext("2d");
    const g = ep.grid_m, v = ep.seen_voxel_m;
    const xs = ep.cells.map((c) => c[0]).concat(ep.objects.map((o) => o.x));
    const zs = ep.cells.map((c) => c[1]).concat(ep.objects.map((o) => o.z));
    const x0 = Math.min(...xs) - 1, x1 = Math.max(...xs) + 1, z0 = Math.min(...zs) - 1, z1 = Math.max(...zs) + 1;
    const scale = Math.min(canvas.width / (x1 - x0), canvas.height / (z1 - z0));
    // +z is up on the map, as THOR's top-down camera shows it.
    const px = (x) => (x - x0) * scale, pz = (z) => canvas.height - (z - z0) * scale;
    ctx.fillStyle = "#1c1c1c";
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    ctx.fillStyle = "#3d4a3d";
    for (const [x, z] of ep.cells) ctx.fillRect(px(x - g / 2), pz(z + g / 2), g * scale, g * scale);
    ctx.fillStyle = "rgba(200,200,200,0.45)";
    for (const [x, z, k] of ep.seen) if (k <= cur) ctx.fillRect(px(x * v), pz((z + 1) * v), v * scale, v * scale);
    const colours = { object: "#ffb000", destination: "#29b6f6", "movable receptacle": "#ab47bc", lamp: "#fff176" };
    for (const o of ep.objects) {
      ctx.fillStyle = colours[o.role] || "#fff";
      ctx.beginPath(); ctx.arc(px(o.x), pz(o.z), 6, 0, 2 * Math.PI); ctx.fill();
    }
    const poses = ep.steps.map((s) => s.pose);
    ctx.strokeStyle = "#ef5350"; ctx.lineWidth = 3; ctx.beginPath();
    poses.slice(0, cur + 1).forEach((p, i) => (i ? ctx.lineTo(px(p[0]), pz(p[1])) : ctx.moveTo(px(p[0]), pz(p[1]))));
    ctx.stroke();
    const p = poses[Math.min(cur, poses.length - 1)];
    if (p) {
      // Heading 0 = +z (up), 1 = +x (right), 2 = −z, 3 = −x.
      const a = [-Math.PI / 2, 0, Math.PI / 2, Math.PI][p[2]];
      const cx = px(p[0]), cz = pz(p[1]);
      ctx.fillStyle = "#fff"; ctx.beginPath();
      ctx.moveTo(cx + 12 * Math.cos(a), cz + 12 * Math.sin(a));
      ctx.lineTo(cx + 7 * Math.cos(a + 2.4), cz + 7 * Math.sin(a + 2.4));
      ctx.lineTo(cx + 7 * Math.cos(a - 2.4), cz + 7 * Math.sin(a - 2.4));
      ctx.closePath(); ctx.fill();
    }
  }

  function route() {
    const h = parseHash();
    if (h.episode) loadEpisode(h.episode, (ep) => showEpisode(ep, +(h.step || 0)));
    else {
      const only = (DATA.index || { episodes: [] }).episodes;
      if (only.length === 1 && only[0].logged) {
        location.hash = "episode=" + encodeURIComponent(only[0].id);
      } else showIndex();
    }
  }
  window.addEventListener("hashchange", route);
  route();
})();
