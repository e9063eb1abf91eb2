// The scene-llm live demo: choose a task, type an instruction, and watch each high-level step
// arrive from the server's event stream (/api/episodes/ID/events). Plain JavaScript, no build.
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const el = (tag, attrs, ...kids) => {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (k === "class") e.className = v;
      else e.setAttribute(k, v);
    }
    for (const k of kids) e.append(k instanceof Node ? k : document.createTextNode(String(k)));
    return e;
  };
  const state = { config: null, task: null, episodes: [], busy: false, searches: 0 };

  function say(message) {
    $("message").textContent = message || "";
  }

  async function api(path, body) {
    const init = body === undefined ? {} : {
      method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
    };
    const r = await fetch(path, init);
    const data = await r.json().catch(() => ({ error: r.status + " " + r.statusText }));
    if (!r.ok) throw new Error(data.error || r.statusText);
    return data;
  }

  // --- choosing a task ----------------------------------------------------------------------
  let searchTimer = null;
  async function search() {
    const q = $("search").value;
    const mine = ++state.searches;
    try {
      const list = await api("/api/tasks?q=" + encodeURIComponent(q));
      if (mine !== state.searches) return; // a later search has answered or will

      $("matched").textContent = list.matched + " tasks" + (list.matched > list.tasks.length ? ", first " + list.tasks.length + " shown" : "");
      $("tasks").replaceChildren(...list.tasks.map((t) => {
        const li = el("li", { "data-task": t.task, title: t.goals.join("\n") },
          t.task.split("/")[0], " ", el("span", { class: "type" }, "(" + t.goals.length + " goals)"));
        if (state.task && state.task.task === t.task) li.classList.add("chosen");
        li.addEventListener("click", () => choose(t));
        return li;
      }));
    } catch (e) { say(e.message); }
  }

  function choose(task) {
    state.task = task;
    for (const li of $("tasks").children) li.classList.toggle("chosen", li.dataset.task === task.task);
    $("repeat").replaceChildren(...task.goals.map((g, i) => el("option", { value: i }, i + ": " + g.slice(0, 60))));
    $("goals").replaceChildren(...task.goals.map((g) => el("li", {}, g)));
    $("scene-facts").textContent = task.task_type + " · " + task.scene;
    pickRepeat();
    setButtons();
  }

  function pickRepeat() {
    const t = state.task;
    if (!t) return;
    const r = Number($("repeat").value || 0);
    $("instruction").value = t.goals[r] || "";
    $("start-frame").src = "/api/start.png?task=" + encodeURIComponent(t.task) + "&repeat=" + r;
    instructionChanged();
  }

  function annotation() {
    return state.task ? state.task.goals[Number($("repeat").value || 0)] || "" : "";
  }

  function instructionChanged() {
    const text = $("instruction").value;
    const max = state.config ? state.config.max_instruction_chars : 500;
    // As the server counts: characters of the trimmed text.
    $("count").textContent = [...text.trim()].length + " / " + max;
    const own = state.task && text.trim() !== annotation().trim();
    $("notice").hidden = !own;
    if (own) {
      $("notice").textContent = "Your own instruction: success is still judged on the task this scene came from (" +
        state.task.task_type + ": \u201c" + annotation() + "\u201d), not on what you typed.";
    }
  }

  // --- episodes -----------------------------------------------------------------------------
  function running() {
    return state.episodes.filter((e) => !e.ended);
  }

  function setButtons() {
    if (state.busy) {
      for (const b of ["run", "step", "pause", "reset"]) $(b).disabled = true;
      return;
    }
    const live = running();
    const any = state.episodes.length > 0;
    $("run").disabled = !state.task || live.some((e) => e.mode === "run");
    $("step").disabled = !state.task || (any && live.length === 0);
    $("pause").disabled = !live.some((e) => e.mode === "run");
    $("reset").disabled = !any;
    $("run").disabled = $("run").disabled || (any && live.length === 0);
  }

  function column(planner) {
    const frames = el("div", { class: "frames" }, ...["rgb", "depth", "seg", "map"].map((k) =>
      el("figure", {}, el("img", { class: k, alt: k }),
        el("figcaption", {}, { rgb: "RGB", depth: "depth", seg: "instances", map: "controller map" }[k]))));
    const legend = el("div", { class: "legend" }, "map:",
      el("i", { style: "background:#cdcdc8" }), "free",
      el("i", { style: "background:#6e503c" }), "blocked",
      el("i", { style: "background:#4682e6" }), "scene memory",
      el("i", { style: "background:#c82828" }), "path",
      el("i", { style: "background:#283cc8" }), "agent");
    const col = el("div", { class: "column" },
      el("h2", {}, planner, el("span", { class: "state" }, "starting…")), frames, legend,
      el("div", { class: "progress" }), el("ol", { class: "steps" }), el("div", { class: "result" }));
    $("columns").append(col);
    return col;
  }

  async function start(planner, mode) {
    const goal = $("instruction").value.trim();
    const body = { task: state.task.task, repeat: Number($("repeat").value || 0), planner, run: mode === "run" };
    if (goal !== annotation().trim()) body.goal = goal;
    const created = await api("/api/episodes", body);
    const ep = { id: created.id, planner, mode, ended: false, col: column(planner), steps: 0 };
    state.episodes.push(ep);
    listen(ep, created.events);
    return ep;
  }

  function listen(ep, url) {
    const es = new EventSource(url);
    ep.source = es;
    const q = (sel) => ep.col.querySelector(sel);
    const setState = (text) => { q(".state").textContent = text; };
    es.addEventListener("start", (m) => {
      const s = JSON.parse(m.data);
      ep.start = s;
      q(".progress").textContent = "goal conditions 0/" + s.goal_conditions_total;
      setState(ep.mode === "run" ? "running" : "paused");
    });
    es.addEventListener("plan", (m) => {
      const p = JSON.parse(m.data);
      const li = el("li", { class: "step pending", "data-n": p.n },
        p.saw ? el("div", { class: "saw" }, "I saw " + p.saw) : "",
        el("div", { class: "next" }, "Next-step: ", el("b", {}, p.step)),
        el("div", { class: "actions" }), el("div", { class: "outcome" }, "executing…"));
      q(".steps").append(li);
      li.scrollIntoView({ block: "nearest" });
      setState("step " + p.n + " under way");
    });
    es.addEventListener("step", (m) => {
      const s = JSON.parse(m.data);
      ep.steps = s.n;
      for (const k of ["rgb", "depth", "seg", "map"]) q("img." + k).src = s.frames[k];
      let li = q('.steps li[data-n="' + s.n + '"]');
      if (!li) { li = el("li", { "data-n": s.n }); q(".steps").append(li); }
      li.className = "step " + (s.failure ? "failed" : "done");
      const acts = s.actions.length ? s.actions.map((a, i) =>
        el("span", { class: a.failure ? "failed" : "" }, (i ? ", " : "") + a.action + (a.failure ? " (failed: " + a.failure + ")" : "")))
        : ["no low-level action"];
      li.replaceChildren(
        s.saw ? el("div", { class: "saw" }, "I saw " + s.saw) : "",
        el("div", { class: "next" }, "Next-step: ", el("b", {}, s.step)),
        el("div", { class: "actions" }, ...acts),
        el("div", { class: "outcome" }, (s.failure ? "failed: " + s.failure : "done") +
          " · goal conditions " + s.goal_conditions_met + "/" + s.goal_conditions_total));
      q(".progress").textContent = "goal conditions " + s.goal_conditions_met + "/" + s.goal_conditions_total +
        " · " + s.memory_voxels + " voxels in the scene memory · " + s.seconds.toFixed(1) + " s";
      setState((ep.mode === "run" ? "running" : "paused") + " after step " + s.n);
    });
    es.addEventListener("end", (m) => {
      const r = JSON.parse(m.data);
      ep.ended = true;
      es.close();
      const res = q(".result");
      res.className = "result " + (r.success ? "ok" : "bad");
      const link = el("a", { href: r.view + "#episode=" + encodeURIComponent(r.view_episode), target: "_blank", class: "view" },
        "open in the viewer");
      res.replaceChildren((r.success ? "SUCCESS" : "FAILURE") + ": " + r.goal_conditions_met + "/" + r.goal_conditions_total +
        " goal conditions, " + r.high_level_steps + " steps, " + r.path_len_agent + " actions (expert " + r.path_len_expert +
        "), " + r.failed_actions + " failed (" + r.ended_because + ") · ", link);
      if (ep.start && ep.start.own_instruction) {
        res.append(el("span", { class: "judged" }, "judged on the scene's own task (" + ep.start.task_type + ": \u201c" +
          ep.start.annotation + "\u201d), not on your instruction"));
      }
      setState("ended");
      setButtons();
    });
    es.addEventListener("error", (m) => {
      // A server's error event carries data; a lost connection does not.
      if (m.data) {
        say(JSON.parse(m.data).message);
      } else if (!ep.ended) {
        say("the connection to the server was lost");
      }
      ep.ended = true;
      es.close();
      setState("stopped");
      setButtons();
    });
  }

  async function command(ep, c) {
    try { await api("/api/episodes/" + ep.id + "/control", { command: c }); } catch (e) { say(e.message); }
  }

  // One press at a time: a double click starts no second episode.
  async function busy(work) {
    if (state.busy) return;
    state.busy = true;
    setButtons();
    try { await work(); } finally { state.busy = false; setButtons(); }
  }

  async function press(mode) {
    say("");
    try {
      if (state.episodes.length === 0) {
        const planners = [$("planner").value];
        if ($("compare").checked) planners.push($("planner2").value);
        const started = [];
        for (const p of planners) started.push(await start(p, mode));
        if (mode === "step") for (const ep of started) await command(ep, "step");
      } else {
        for (const ep of running()) {
          ep.mode = mode;
          await command(ep, mode);
        }
      }
    } catch (e) { say(e.message); }
    setButtons();
  }

  async function pause() {
    for (const ep of running()) {
      ep.mode = "pause";
      await command(ep, "pause");
      // The step under way finishes first; its step event then says "paused after".
      ep.col.querySelector(".state").textContent = "pausing after the step under way…";
    }
    setButtons();
  }

  async function reset() {
    for (const ep of running()) {
      await command(ep, "stop");
      if (ep.source) ep.source.close();
    }
    state.episodes = [];
    $("columns").replaceChildren();
    say("");
    setButtons();
  }

  async function init() {
    try {
      state.config = await api("/api/config");
      const options = () => state.config.planners.map((p) => el("option", { value: p }, p));
      $("planner").replaceChildren(...options());
      $("planner2").replaceChildren(...options());
      if (state.config.planners.length > 1) $("planner2").value = state.config.planners[1];
    } catch (e) { say(e.message); }
    $("search").addEventListener("input", () => { clearTimeout(searchTimer); searchTimer = setTimeout(search, 150); });
    $("repeat").addEventListener("change", pickRepeat);
    $("instruction").addEventListener("input", instructionChanged);
    $("compare").addEventListener("change", () => { $("planner2").disabled = !$("compare").checked; });
    $("run").addEventListener("click", () => busy(() => press("run")));
    $("step").addEventListener("click", () => busy(() => press("step")));
    $("pause").addEventListener("click", () => busy(pause));
    $("reset").addEventListener("click", () => busy(reset));
    await search();
  }
  init();
})();
