/* Participant landing page: the explanation, then the viser viewer of this participant's pairs. */
"use strict";
(function () {
  const cfg = window.PREFNAV || {};
  const $ = (id) => document.getElementById(id);
  const token = decodeURIComponent(location.pathname.replace(/^\/p\//, "").replace(/\/.*$/, ""));
  const SEEN = "prefnav.introSeen";

  if (!cfg.valid) { $("invalid").hidden = false; return; }
  if (cfg.study) $("study-name").textContent = cfg.study;
  if (cfg.pairs) $("pairs-text").textContent = cfg.pairs === 1 ? "1 pair" : cfg.pairs + " pairs";
  if (!cfg.watchToVote) $("step-watch").textContent = "Watch as much as you need; you can vote at any time.";

  function startViewer() {
    $("intro").hidden = true;
    $("viewer-wrap").hidden = false;
    $("legend").hidden = false;
    $("help").hidden = false;
    const frame = $("viewer");
    if (!frame.src) {
      const src = window.prefnavViewerSrc("/" + encodeURIComponent(token));
      if (!src) { frame.replaceWith(Object.assign(document.createElement("p"), {className: "intro card error",
        textContent: "The viewer is not running. Please tell the study team."})); return; }
      frame.src = src;
    }
    try { localStorage.setItem(SEEN, "1"); } catch (e) { /* private mode */ }
    setTimeout(() => frame.focus(), 300);
  }

  $("start").addEventListener("click", startViewer);
  $("help").addEventListener("click", () => {
    const card = $("modal-card");
    card.innerHTML = "";
    const clone = $("intro").cloneNode(true);
    clone.hidden = false; clone.id = "intro-copy"; clone.className = "";
    const btn = clone.querySelector("#start");
    btn.id = ""; btn.textContent = "Back to the robots";
    btn.addEventListener("click", () => { $("modal").hidden = true; });
    card.appendChild(clone);
    $("modal").hidden = false;
  });
  $("modal").addEventListener("click", (e) => { if (e.target === $("modal")) $("modal").hidden = true; });

  let seen = false;
  try { seen = localStorage.getItem(SEEN) === "1"; } catch (e) { /* private mode */ }
  if (seen) startViewer(); else $("intro").hidden = false;
})();
