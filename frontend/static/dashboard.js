/* Experimenter dashboard: plain JS over the REST API. The admin token is asked once and kept in
 * localStorage; participant links (shown by the API only at creation) are kept there too. */
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const TOKEN_KEY = "prefnav.adminToken";
  const LINKS_KEY = (id) => `prefnav.links.${id}`;
  const PARAMS = {  // SPEC §1 Table I bounds and units
    w_stop: [-1, 0, ""], w_socialLimit: [0, 4, "s"], w_social: [-1, 0, ""], w_maxV: [0.33, 1.2, "m/s"],
    w_accV: [0.5, 2, "m/s²"], w_maxW: [0.33, 1.2, "rad/s"], w_accW: [0.25 * Math.PI, Math.PI, "rad/s²"],
  };
  const STATE_TEXT = {draft: "draft", collecting: "collecting votes", training: "training", ready: "ready",
    validating: "validating", done: "done"};
  const TOP_CANDIDATES = 10;
  const S = {allCandidates: false, token: null, studies: [], selected: null, summaryKey: null, queriesKey: null, qIter: null, timer: null};

  // ------------------------------------------------------------------ API

  async function api(path, opts) {
    opts = opts || {};
    const headers = Object.assign({"Authorization": "Bearer " + S.token}, opts.body ? {"Content-Type": "application/json"} : {});
    const r = await fetch(path, Object.assign({}, opts, {headers}));
    if (r.status === 401 || r.status === 403) { logout("That token was not accepted."); throw new Error("unauthorised"); }
    const isJson = (r.headers.get("content-type") || "").includes("json");
    const body = isJson ? await r.json() : await r.text();
    if (!r.ok) {
      let msg = body && body.detail !== undefined ? body.detail : String(body);
      if (Array.isArray(msg)) msg = msg.map((d) => `${(d.loc || []).slice(1).join(".")}: ${d.msg}`).join("; ");
      const e = new Error(msg); e.status = r.status; throw e;
    }
    return body;
  }

  // ------------------------------------------------------------------ login

  function logout(message) {
    try { localStorage.removeItem(TOKEN_KEY); } catch (e) { /* ignore */ }
    S.token = null;
    clearInterval(S.timer);
    $("app").hidden = true; $("logout").hidden = true; $("login").hidden = false;
    $("login-error").textContent = message || "";
  }

  async function login(token) {
    S.token = token;
    try {
      await api("/api/studies");
    } catch (e) {
      if (e.message !== "unauthorised") $("login-error").textContent = "Cannot reach the server: " + e.message;
      return;
    }
    try { localStorage.setItem(TOKEN_KEY, token); } catch (e) { /* private mode */ }
    $("login").hidden = true; $("app").hidden = false; $("logout").hidden = false;
    const want = Number(new URLSearchParams(location.search).get("study")) || null;
    await refresh();
    if (want) select(want); else if (S.studies.length && !S.selected) select(S.studies[S.studies.length - 1].id);
    clearInterval(S.timer);
    S.timer = setInterval(() => refresh().catch(() => {}), 2000);
  }

  $("login-form").addEventListener("submit", (ev) => { ev.preventDefault(); login($("token").value.trim()); });
  $("logout").addEventListener("click", () => logout(""));

  // ------------------------------------------------------------------ studies

  async function refresh() {
    S.studies = await api("/api/studies");
    renderList();
    const st = S.studies.find((s) => s.id === S.selected);
    if (st) await renderStudy(st);
  }

  function renderList() {
    const ul = $("studies");
    ul.innerHTML = "";
    $("no-studies").hidden = S.studies.length > 0;
    for (const st of S.studies.slice().reverse()) {
      const li = document.createElement("li");
      li.className = st.id === S.selected ? "sel" : "";
      li.innerHTML = `<span><b>#${st.id}</b> ${esc(st.name)}</span>`;
      li.appendChild(badge(st));
      li.addEventListener("click", () => select(st.id));
      ul.appendChild(li);
    }
  }

  function badge(st) {
    const b = document.createElement("span");
    const failed = st.job && st.job.status === "failed";
    b.className = "badge " + (failed ? "failed" : st.state);
    b.textContent = failed ? "job failed" : STATE_TEXT[st.state] || st.state;
    return b;
  }

  function select(id) {
    const st = S.studies.find((s) => s.id === id);
    if (!st) {  // a link to a study that is not (or no longer) there: say so, show no empty study
      S.selected = null;
      history.replaceState(null, "", location.pathname);
      $("study").hidden = true; $("empty").hidden = false;
      $("empty").textContent = `There is no study #${id}. Select a study on the left, or create one.`;
      renderList();
      return;
    }
    S.selected = id; S.summaryKey = null; S.queriesKey = null; S.qIter = null;
    history.replaceState(null, "", "?study=" + id);
    $("empty").textContent = "Select a study on the left, or create one.";
    $("empty").hidden = true; $("study").hidden = false;
    renderList();
    renderStudy(st);
  }

  // A job's error is "Type: message" and then the traceback's last frames.
  function firstLine(text) { return text ? text.split("\n")[0] : ""; }

  // The icon of a job's status: drawn by app.css, so it shows without emoji fonts (a lab PC's
  // Chromium drew the hourglass glyph as an empty box).
  function jobIcon(job) {
    return !job ? "" : job.status === "failed" ? "failed" : job.status === "done" ? "done" : "busy";
  }

  function jobText(job, st) {
    if (!job) return "No background job yet.";
    // After the last iteration no next pairs are rendered: the validation (if any) is started by hand.
    const next = job.iteration < st.iterations ? ` and rendering the pairs of iteration ${job.iteration + 1}` : "";
    const what = {prepare: `rendering the pairs of iteration ${job.iteration}`,
      train: `training the utility net on iteration ${job.iteration}'s votes${next}`,
      validation: "rendering the validation pairs"}[job.kind] || `${job.kind} ${job.iteration}`;
    const reason = firstLine(job.error);
    if (job.status === "failed") return `Failed: ${what}, after ${job.attempts} attempt${job.attempts === 1 ? "" : "s"}: ` +
      `${reason || "unknown error"}. Fix the cause, then click "Retry the failed job".`;
    if (job.status === "running") return `Running: ${what}` + (job.progress ? ` (${Math.round(job.progress * 100)}%)` : "") +
      (job.attempts > 1 ? `, attempt ${job.attempts}` : "") + (reason ? `; last error: ${reason}` : "");
    const wait = job.not_before ? Math.ceil((new Date(job.not_before) - Date.now()) / 1000) : 0;
    if (job.status === "pending") return `Queued: ${what}` + (reason ? `; retrying after: ${reason}` : "") +
      (wait > 0 ? ` (next attempt in ${wait} s)` : "");
    return `Done: ${what}.`;
  }

  async function renderStudy(st) {
    $("s-name").textContent = `#${st.id} ${st.name}`;
    const b = $("s-state"); const nb = badge(st); b.className = nb.className; b.textContent = nb.textContent;
    const validates = st.settings.validation_per_participant > 0;
    $("s-round").textContent = st.state === "validating" || st.state === "done" ? `${st.iterations} iteration${st.iterations === 1 ? "" : "s"}` + (validates ? " + validation" : "")
      : `iteration ${st.iteration} of ${st.iterations}` + (st.prepared > st.iteration ? ` · iteration ${st.prepared} rendered` : "");
    $("s-created").textContent = "created " + new Date(st.created_at).toLocaleString();
    const jt = jobText(st.job, st), ji = jobIcon(st.job), sj = $("s-job");
    if (sj.textContent !== jt || sj.dataset.icon !== ji) {  // rebuilt only on a change: the spinner keeps turning
      sj.dataset.icon = ji;
      sj.replaceChildren(...(ji ? [Object.assign(document.createElement("span"), {className: "icon icon-" + ji})] : []),
        document.createTextNode(jt));
      if (ji) sj.firstChild.setAttribute("aria-hidden", "true");
    }
    $("s-job").className = "small " + (st.job && st.job.status === "failed" ? "error" : "");
    const trace = st.job && st.job.error && st.job.status !== "done" ? st.job.error.split("\n").slice(1).join("\n").trim() : "";
    $("s-job-trace").hidden = !trace;
    if ($("s-job-trace-text").textContent !== trace) $("s-job-trace-text").textContent = trace;  // keeps it open
    const cfg = st.settings;
    $("s-settings").textContent = `· ${st.progress.length} participants, ${cfg.pairs_per_participant} pairs each, ` +
      `${cfg.agents} robots, ${cfg.steps} steps, ${cfg.layout}` + (cfg.auto_advance ? ", auto-advance" : "");

    const bi = $("btn-iteration"), bv = $("btn-validation"), br = $("btn-retry");
    // A job that failed for good stops the study until it is run again (after its cause is fixed).
    const stuck = st.next_action === "retry_job";
    br.hidden = !stuck; br.disabled = !stuck;
    const late = st.state === "validating" || st.state === "done";
    // The button of the next step is the blue one: "Start validation" once the iterations are done.
    const validationNext = st.next_action === "start_validation";
    bi.classList.toggle("primary", !late && !validationNext);
    bv.classList.toggle("primary", validationNext);
    bi.disabled = st.next_action !== "start_iteration";
    bi.textContent = late || st.iteration >= st.iterations && st.state === "ready" ? "All iterations done"
      : st.state === "training" ? `Training on iteration ${st.iteration}` + (stuck ? " failed" : "…")
      : st.state === "collecting" ? `Collecting iteration ${st.iteration}…`
      : stuck ? `Iteration ${st.iteration + 1} not rendered`
      : st.next_action === "wait_for_render" ? `Iteration ${st.iteration + 1} is rendering…`
      : `Start iteration ${st.iteration + 1}`;
    bv.disabled = st.next_action !== "start_validation";
    bv.textContent = !validates ? "No validation"
      : st.state === "validating" ? (stuck ? "Validation not rendered" : st.next_action === "wait_for_render" ? "Validation is rendering…" : "Validation running")
      : st.state === "done" ? "Validation done" : "Start validation";

    renderParticipants(st);
    const key = [st.id, st.state, st.iteration, st.prepared, st.job && st.job.status].join("|");
    if (key !== S.summaryKey) { S.summaryKey = key; renderSummary(st).catch(showError); renderReliability(st).catch(showError); }
    const votes = st.progress.reduce((a, p) => a + p.voted, 0);
    const qkey = key + "|" + votes + "|" + S.qIter;
    if (qkey !== S.queriesKey) { S.queriesKey = qkey; renderQueries(st).catch(showError); }
  }

  function storedLinks(id) {
    try { return JSON.parse(localStorage.getItem(LINKS_KEY(id)) || "null"); } catch (e) { return null; }
  }

  function renderParticipants(st) {
    const links = storedLinks(st.id);
    const byName = Object.fromEntries((links ? links.participants : []).map((p) => [p.name, p]));
    const tb = $("participants");
    tb.innerHTML = "";
    const total = st.progress.reduce((a, p) => a + p.assigned, 0), voted = st.progress.reduce((a, p) => a + p.voted, 0);
    $("p-title").textContent = total ? `Participants · ${voted} of ${total} votes this round` : "Participants";
    for (const p of st.progress) {
      const tr = document.createElement("tr");
      const frac = p.assigned ? p.voted / p.assigned : 0;
      const link = byName[p.name];
      tr.innerHTML = `<td>${esc(p.name)}</td>
        <td><div class="row"><div class="bar ${p.assigned && p.voted === p.assigned ? "done" : ""}" style="flex:1">
          <span style="width:${Math.round(frac * 100)}%"></span></div>
          <span class="small muted" style="min-width:3.5rem">${p.assigned ? `${p.voted} / ${p.assigned}` : "—"}</span></div></td>
        <td class="small"></td>`;
      const td = tr.lastElementChild;
      if (link) {
        const a = document.createElement("a"); a.href = link.url; a.target = "_blank"; a.rel = "noopener";
        a.textContent = link.url.replace(/(\/p\/.{6}).*/, "$1…"); a.title = "open as this participant";
        const btn = document.createElement("button"); btn.className = "small"; btn.textContent = "Copy";
        btn.addEventListener("click", () => copy(link.url, btn));
        td.append(btn, " ", a);
      } else {
        td.innerHTML = '<span class="muted">shown only at creation (not in this browser)</span>';
      }
      tb.appendChild(tr);
    }
    $("copy-all").hidden = $("download-links").hidden = !links;
  }

  $("copy-all").addEventListener("click", (ev) => {
    const links = storedLinks(S.selected);
    if (links) copy(links.participants.map((p) => `${p.name}: ${p.url}`).join("\n"), ev.target);
  });
  $("download-links").addEventListener("click", () => {
    const links = storedLinks(S.selected);
    if (links) download(new Blob([JSON.stringify(links, null, 1)], {type: "application/json"}), `study-${S.selected}-links.json`);
  });

  async function copy(text, btn) {
    try { await navigator.clipboard.writeText(text); }
    catch (e) {  // http pages without clipboard permission
      const ta = Object.assign(document.createElement("textarea"), {value: text});
      document.body.appendChild(ta); ta.select(); document.execCommand("copy"); ta.remove();
    }
    const old = btn.textContent; btn.textContent = "Copied"; setTimeout(() => { btn.textContent = old; }, 1200);
  }

  // ------------------------------------------------------------------ actions

  async function action(path, btn) {
    $("s-action-error").textContent = "";
    btn.disabled = true;
    try { await api(path, {method: "POST"}); } catch (e) { $("s-action-error").textContent = e.message; }
    await refresh();
  }
  $("btn-iteration").addEventListener("click", (ev) => action(`/api/studies/${S.selected}/iterations`, ev.target));
  $("btn-validation").addEventListener("click", (ev) => action(`/api/studies/${S.selected}/validation`, ev.target));
  $("cand-all").addEventListener("click", () => {
    S.allCandidates = !S.allCandidates; S.summaryKey = null;
    const st = S.studies.find((x) => x.id === S.selected);
    if (st) renderStudy(st); else refresh();
  });
  $("btn-retry").addEventListener("click", (ev) => action(`/api/studies/${S.selected}/retry`, ev.target));

  async function exportAs(fmt) {
    const r = await fetch(`/api/studies/${S.selected}/export?format=${fmt}`, {headers: {"Authorization": "Bearer " + S.token}});
    if (!r.ok) { $("s-action-error").textContent = `export failed (${r.status})`; return; }
    download(await r.blob(), `study-${S.selected}.${fmt}`);
  }
  $("export-json").addEventListener("click", () => exportAs("json"));
  $("export-csv").addEventListener("click", () => exportAs("csv"));

  function download(blob, name) {
    const a = Object.assign(document.createElement("a"), {href: URL.createObjectURL(blob), download: name});
    document.body.appendChild(a); a.click(); setTimeout(() => { URL.revokeObjectURL(a.href); a.remove(); }, 500);
  }

  $("create-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const f = ev.target, err = $("create-error");
    err.textContent = "";
    const body = {name: f.name.value.trim(), participants: f.participants.value.split(/[\n,]+/).map((s) => s.trim()).filter(Boolean)};
    for (const k of ["iterations", "pairs_per_participant", "validation_per_participant", "steps", "agents", "seed"]) {
      if (f[k].value !== "") body[k] = Number(f[k].value);
    }
    if (f.controller.value) body.controller = f.controller.value;
    body.watch_to_vote = f.watch_to_vote.checked;
    body.allow_equal = f.allow_equal.checked;
    body.auto_advance = f.auto_advance.checked;
    const opt = {};
    for (const k of ["n_update", "n_sample", "n_forward", "n_top"]) if (f[k].value !== "") opt[k] = Number(f[k].value);
    if (Object.keys(opt).length) body.optimizer = opt;
    const btn = f.querySelector("button[type=submit]");
    btn.disabled = true;
    try {
      const created = await api("/api/studies", {method: "POST", body: JSON.stringify(body)});
      try { localStorage.setItem(LINKS_KEY(created.id), JSON.stringify({study: created.id, name: created.name,
        participants: created.participants})); } catch (e) { /* ignore */ }
      f.reset();
      await refresh();
      select(created.id);
      $("links-notice").hidden = false;
    } catch (e) {
      err.textContent = e.message;
    } finally { btn.disabled = false; }
  });

  // ------------------------------------------------------------------ results

  function wText(name, v) {
    const u = PARAMS[name] ? PARAMS[name][2] : "";
    return `${v.toFixed(2)}${u ? " " + u : ""}`;
  }

  async function renderReliability(st) {
    const [rel, ex] = await Promise.all([api(`/api/studies/${st.id}/reliability`), api(`/api/studies/${st.id}/exclusions`)]);
    if (st.id !== S.selected) return;
    const share = (f) => f.of ? `${Math.round(100 * f.rate)}% (${f.same} of ${f.of})` : '<span class="muted">none yet</span>';
    const tb = $("reliability");
    tb.replaceChildren(...rel.participants.map((p) => {
      const tr = document.createElement("tr");
      tr.dataset.participant = p.name;
      tr.className = (p.attention.flagged ? "flagged-row " : "") + (p.excluded ? "excluded-row" : "");
      tr.innerHTML = `<td>${esc(p.name)}</td><td class="num">${p.votes}</td>
      <td>${share(p.self_consistency)}</td><td>${share(p.model_agreement)}</td>
      <td class="num">${p.median_judge_s === null ? "—" : p.median_judge_s.toFixed(1) + " s"}</td>
      <td class="attention">${p.attention.of ? `${p.attention.passed} of ${p.attention.of} passed` : '<span class="muted">none yet</span>'}${p.attention.flagged ? ` <strong class="flagged" title="more than ${Math.round(100 * (rel.settings.attention_fail_share ?? 0.25))}% of the checks failed">flagged</strong>` : ""}</td>
      <td class="training">${p.excluded ? '<em class="excluded">excluded from training</em>' : '<span class="included">included</span>'} </td>`;
      const btn = document.createElement("button");
      btn.className = "small"; btn.textContent = p.excluded ? "Include" : "Exclude";
      btn.title = p.excluded ? "take this participant's votes into the next training again" : "leave this participant's votes out of the next training";
      btn.addEventListener("click", () => changeExclusion(st, p.name, !p.excluded, btn));
      tr.lastElementChild.appendChild(btn);
      return tr;
    }));
    $("excl-log").innerHTML = ex.log.map((e) => `<tr><td class="small">${esc(new Date(e.at).toLocaleString())}</td><td>${esc(e.participant)}</td>
      <td>${e.excluded ? "excluded" : "included again"}</td><td>${e.reason ? esc(e.reason) : '<span class="muted">—</span>'}</td></tr>`).join("");
    $("excl-empty").textContent = ex.log.length ? (ex.excluded.length ? `Excluded now: ${ex.excluded.join(", ")}.` : "Nobody is excluded now.")
      : "No exclusions yet: every participant's votes are trained on.";
    const ag = rel.agreement, set = rel.settings;
    $("rel-design").textContent = `"About equal" ${set.allow_equal ? "on" : "off"}; repeats ${Math.round(100 * (set.repeat_share || 0))}%` +
      `; pairs of others ${Math.round(100 * (set.shared_share || 0))}%` +
      `; attention checks ${Math.round(100 * (set.attention_rate || 0))}% (flagged above ${Math.round(100 * (set.attention_fail_share ?? 0.25))}% failed)`;
    $("rel-alpha").textContent = `Agreement between participants (${ag.statistic}): ` +
      (ag.alpha === null ? "undefined" : ag.alpha.toFixed(2)) +
      (ag.ci95 ? `, 95% CI [${ag.ci95[0].toFixed(2)}, ${ag.ci95[1].toFixed(2)}]` : "") + `, over ${ag.units} pairs judged by more than one.`;
  }

  async function changeExclusion(st, name, excluded, btn) {
    $("excl-error").textContent = "";
    btn.disabled = true;
    const reason = $("excl-reason").value.trim();
    const body = {participant: name, excluded};
    if (reason) body.reason = reason;
    try {
      await api(`/api/studies/${st.id}/exclusions`, {method: "POST", body: JSON.stringify(body)});
      $("excl-reason").value = "";
    } catch (e) {
      if (e.message !== "unauthorised") $("excl-error").textContent = `${name}: ${e.message}`;
    }
    await renderReliability(st).catch(showError);
  }

  async function renderSummary(st) {
    const sm = await api(`/api/studies/${st.id}/summary`);
    const has = sm.preferences_fitted > 0 && sm.candidates.length > 0;
    $("results").hidden = !has; $("results-empty").hidden = has;
    if (!has) return;
    const names = sm.param_names;
    const best = sm.w_best;
    // the study's own w_best (status, export) is set once the last iteration is trained
    const final = st.w_best !== null && st.w_best !== undefined;
    $("w-best-when").textContent = best && !final ? `so far, after iteration ${sm.history.length}; final after iteration ${st.iterations}` : "";
    $("w-best").innerHTML = best ? names.map((n, i) => `<dt>${n}</dt><dd>${wText(n, best[i])}</dd>`).join("")
      : "<dt>—</dt><dd>after the first iteration</dd>";
    const ag = sm.model_agreement;
    $("agreement").textContent = (ag ? `The model agrees with ${ag.agree} of ${ag.of} votes (${Math.round(ag.rate * 100)}%). ` : "") +
      "Votes per participant: " + Object.entries(sm.votes_per_participant).map(([n, v]) => `${n} ${v}`).join(", ") + ".";

    const C = window.prefnavCharts;
    const hist = $("chart-history"); hist.innerHTML = "";
    if (sm.history.length) hist.appendChild(C.line({xs: sm.history.map((h) => h.iteration), ys: sm.history.map((h) => h.mu ?? 0),
      xlabel: "iteration", ylabel: "μ(w_best)", width: 560}));
    else hist.innerHTML = '<p class="muted small">after the first iteration</p>';
    const val = $("chart-validation"); val.innerHTML = "";
    const v = sm.validation;
    if (!(st.settings.validation_per_participant > 0)) {
      val.innerHTML = '<p class="muted small">This study has no validation (validation judgements per participant: 0).</p>';
    } else val.appendChild(C.proportion(v && v.n ? {k: v.k, n: v.n, lo: v.ci95[0], hi: v.ci95[1]} : {k: 0, n: 0}));
    if (v) val.appendChild(Object.assign(document.createElement("p"), {className: "small muted",
      textContent: `${v.n} of ${v.total} validation judgements in`}));
    if (v && v.included) {  // someone is excluded: the same figure over the others' judgements
      const inc = v.included;
      val.appendChild(Object.assign(document.createElement("p"), {className: "small", id: "validation-included",
        textContent: `Without ${inc.excluded.join(", ")} (excluded): w_best preferred in ${inc.k} of ${inc.n}` +
          (inc.n ? ` (95% CI ${Math.round(inc.ci95[0] * 100)}–${Math.round(inc.ci95[1] * 100)} %)` : "")}));
    }

    const grid = $("charts-params"); grid.innerHTML = "";
    const isBest = (w) => best && w.every((x, i) => Math.abs(x - best[i]) < 1e-9);
    names.forEach((n, i) => {
      const div = document.createElement("div"); div.className = "chart";
      div.innerHTML = `<div class="ct">${n}${PARAMS[n] && PARAMS[n][2] ? ` (${PARAMS[n][2]})` : ""}</div>`;
      div.appendChild(C.scatter({
        points: sm.candidates.map((c) => ({x: c.w[i], y: c.mu, err: c.sigma, hi: isBest(c.w),
          title: `${n} = ${c.w[i].toFixed(2)}: μ ${c.mu.toFixed(3)} ± ${c.sigma.toFixed(3)}`})),
        xlabel: n, ylabel: "μ", xdomain: PARAMS[n] ? PARAMS[n].slice(0, 2) : null}));
      grid.appendChild(div);
    });

    // The table lists the top rows (the charts above show every candidate); "Show all" lists the rest.
    const shown = S.allCandidates ? sm.candidates : sm.candidates.slice(0, TOP_CANDIDATES);
    $("cand-count").textContent = shown.length < sm.candidates.length
      ? `(top ${shown.length} of ${sm.candidates.length}, highest μ first)` : `(${sm.candidates.length}, highest μ first)`;
    const more = $("cand-all");
    more.hidden = sm.candidates.length <= TOP_CANDIDATES;
    more.textContent = S.allCandidates ? `Show the top ${TOP_CANDIDATES}` : `Show all ${sm.candidates.length}`;
    $("cand-head").innerHTML = "<tr><th class=num>#</th>" + names.map((n) => `<th class=num>${n.replace("w_", "")}</th>`).join("") +
      "<th class='num greek'>μ ± σ</th><th class=num title='votes on pairs with this w (rendered pairs not yet voted on in brackets)'>judged</th></tr>";
    $("cand-body").innerHTML = shown.map((c, j) => `<tr${isBest(c.w) ? ' style="background:#fef2f2"' : ""}><td class=num>${j + 1}</td>` +
      c.w.map((x) => `<td class=num>${x.toFixed(2)}</td>`).join("") +
      `<td class=num>${c.mu.toFixed(3)} ± ${c.sigma.toFixed(3)}</td><td class=num>${c.times_judged}${c.times_queried > c.times_judged ? ` (+${c.times_queried - c.times_judged})` : ""}</td></tr>`).join("");
  }

  // ------------------------------------------------------------------ pairs and replays

  async function renderQueries(st) {
    const sel = $("q-iter");
    const last = Math.max(st.iteration, st.prepared);
    const opts = [];
    for (let k = 1; k <= Math.min(last, st.iterations); k++) opts.push([k, `iteration ${k}`]);
    // a study with validation 0 ends without a validation round: there is none to list
    const validated = (st.state === "validating" || st.state === "done") && st.settings.validation_per_participant > 0;
    if (validated) opts.push([st.iterations + 1, "validation"]);
    if (!opts.length) { sel.innerHTML = ""; $("queries").innerHTML = ""; $("q-empty").textContent = "No pairs rendered yet."; return; }
    if (S.qIter === null || !opts.some(([k]) => k === S.qIter)) {
      S.qIter = validated ? st.iterations + 1 : Math.max(1, Math.min(st.iteration || 1, last));
    }
    sel.innerHTML = opts.map(([k, t]) => `<option value="${k}" ${k === S.qIter ? "selected" : ""}>${t}</option>`).join("");
    let data;
    try { data = await api(`/api/studies/${st.id}/iterations/${S.qIter}`); }
    catch (e) { $("queries").innerHTML = ""; $("q-empty").textContent = e.status === 404 ? "Not rendered yet." : e.message; return; }
    $("q-empty").textContent = `${data.queries.filter((q) => q.choice).length} of ${data.queries.length} pairs answered. ` +
      "Replays open the 3D viewer with both w.";
    $("queries").innerHTML = data.queries.map((q) => `<tr><td class=num>${q.index + 1}</td><td>${esc(q.participant)}</td>
      <td>${q.choice ? `<b class="${q.choice.toLowerCase()}">${q.choice}</b>` : '<span class="muted">—</span>'}</td>
      <td><a href="/dashboard/replay?t=${q.trajectory_A}" target="_blank" rel="noopener">#${q.trajectory_A}</a></td>
      <td><a href="/dashboard/replay?t=${q.trajectory_B}" target="_blank" rel="noopener">#${q.trajectory_B}</a></td>
      <td><a class="button small" href="/dashboard/replay?t=${q.trajectory_A},${q.trajectory_B}" target="_blank" rel="noopener">Replay pair</a></td></tr>`).join("");
  }
  $("q-iter").addEventListener("change", (ev) => {
    S.qIter = Number(ev.target.value); S.queriesKey = null;
    const st = S.studies.find((s) => s.id === S.selected); if (st) renderStudy(st);
  });

  // ------------------------------------------------------------------ misc

  function esc(s) { return String(s).replace(/[&<>"']/g, (c) => ({"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;"}[c])); }
  function showError(e) { if (e.message !== "unauthorised") $("s-action-error").textContent = e.message; }

  let saved = null;
  try { saved = localStorage.getItem(TOKEN_KEY); } catch (e) { /* ignore */ }
  if (saved) login(saved); else $("login").hidden = false;
})();
