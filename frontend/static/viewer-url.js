/* Where the viser viewer is: the page's host at the viewer port, or a configured public URL.
 * The viewer learns who is watching from the websocket *path* (the query string stays in the browser). */
"use strict";
window.prefnavViewerSrc = function (path) {
  const cfg = window.PREFNAV || {};
  let ws = cfg.viserUrl;
  if (!ws) {
    if (!cfg.viserPort) return null;
    ws = (location.protocol === "https:" ? "wss://" : "ws://") + location.hostname + ":" + cfg.viserPort;
  }
  const http = ws.replace(/^ws/, "http");
  return http + "/?websocket=" + encodeURIComponent(ws + path);
};
