"""The participant viewer: a viser server beside the API, one scene and GUI per browser.

This module connects clients and loads their pairs; the parts each have a module of their own:
:mod:`server.viewer_scene` (the 3D scene, overlays and plots), :mod:`server.viewer_playback`
(play, slider, speeds, the frame thread), :mod:`server.viewer_vote` (the judgement),
:mod:`server.viewer_state` (what they share), :mod:`server.viewer_geometry` and
:mod:`server.viewer_numbers` (pure functions).

Who is connecting is read from the websocket request path (DESIGN.md, "Participant UI"): the
landing page ``/p/<token>`` embeds viser's bundled client with ``?websocket=ws://HOST:PORT/<token>``;
the page's query string never reaches the server, but the websocket path does, and
:func:`websocket_path` reads it from viser's websocket server (``tests/server/test_viewer.py``
guards that mechanism for the pinned viser version). Paths:

- ``/<participant token>``: the participant's next pair, votes, waiting and done states.
- ``/replay/<admin token>/<trajectory id>[/<trajectory id>]``: the experimenter's replay of any
  trajectory (or two side by side), with their w, no voting.

Per client: both cafes in one scene (B shifted in x), 10 robots per side as one batched mesh
each, short trails, per-robot speed labels; one synchronised playback (play/pause, scrub,
1x/2x/4x) driven from Python by a single playback thread for all clients. Robot poses update
at :data:`FPS` on a fixed schedule, each speed label follows its robot once it lags by
:data:`LABEL_SLACK_M`, numbers, label texts and the slider update at :data:`NUMBERS_HZ`, the plots
at :data:`PLOT_HZ`: every update is a websocket message, and one thread sends them for all clients
(``benchmarks/viewer_load.py`` measures how many it keeps at full rate). A reload is a new viser client: the pair comes
from the database (the participant's first unanswered query) and the playback position and
"watched to the end" come from :attr:`StudyViewer.progress`, keyed by participant and query,
never by client id. Votes and first showings go through the server's vote writer
(:mod:`server.vote_batch`), exactly like ``POST /api/me/votes`` and ``GET /api/me/next``.

Parts: :mod:`server.viewer_geometry` (meshes of a layout and the robot), :mod:`server.viewer_numbers`
(the panel's numbers, speed texts and buttons, which speed labels show); this module keeps the
connections, the per-client scene and panel, playback and votes, which share one session lock.

viser runs GUI callbacks on a thread pool and only prints their exceptions (STYLE.md 9): every
callback here takes the session lock and logs its own failures.
"""
from __future__ import annotations

import html
import threading
import time
from collections import OrderedDict
from typing import TYPE_CHECKING, Callable

from server import services as svc
from server.models import Participant
from server.models import Trajectory as TrajRow
from server.security import token_matches
from server.viewer_geometry import (ROBOT_HEIGHT, WALL_HEIGHT, _extrude, _merge, _quat_z,  # noqa: F401
                                    _robot_mesh, cafe_meshes)
from server.viewer_numbers import (ROWS, SIDE_HEX, SPEED_MARK, SPEEDS, _num, labels_apart,  # noqa: F401
                                   numbers_at, numbers_html, speed_options, speed_text)
from sim import params as P

from server.viewer_playback import PlaybackMixin, advance_playback  # noqa: F401
from server.viewer_scene import SceneMixin
from server.viewer_vote import VoteMixin
from server.vote_batch import VoteWriter

# The parts' shared state and constants live in server.viewer_state; callers keep importing them
# from here.
from server.viewer_state import *  # noqa: F401,F403
from server.viewer_state import _guarded, _icon  # noqa: F401

if TYPE_CHECKING:  # viser is imported lazily: the API runs without the viewer too
    import viser

    from server.db import Database


def _link_out_of_frame(message: str, url: str) -> str:
    """The markdown link back to the recruitment site as an anchor that opens in the whole tab:
    the viewer is an iframe, a markdown link would load the platform inside it, and platforms
    refuse to be framed (X-Frame-Options), leaving an error where the way back should be."""
    anchor = f'<a href="{html.escape(url, quote=True)}" target="_top">{svc.RETURN_LINK_TEXT}</a>'
    return message.replace(f"[{svc.RETURN_LINK_TEXT}]({url})", anchor, 1)


class StudyViewer(SceneMixin, PlaybackMixin, VoteMixin):
    """The viser server of the study: builds each client's scene and GUI and plays them back."""

    def __init__(self, db: "Database", notify: Callable[[], None], host: str = "127.0.0.1", port: int = 8080,
                 admin_token: str | None = None, votes: VoteWriter | None = None):
        self.db, self.notify, self.host, self.requested_port = db, notify, host, port
        # The server's writer (``app.state.votes``): a write transaction of the viewer's own
        # would queue for the write lock and fsync in front of the REST API's votes, as the
        # first showings did before they joined its group commits. Alone, a writer of its own.
        self._own_votes = votes is None
        self.votes = VoteWriter(db, on_commit=notify) if votes is None else votes
        self.admin_token = admin_token
        self.server: "viser.ViserServer | None" = None
        self.sessions: dict[int, ClientSession] = {}
        self.progress: dict[tuple[int, int], PairProgress] = {}
        self._side_cache: OrderedDict[tuple[int, bool], SideData] = OrderedDict()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._robot = _robot_mesh()

    # ------------------------------------------------------------ lifecycle

    @property
    def port(self) -> int | None:
        return None if self.server is None else self.server.get_port()

    def start(self) -> "StudyViewer":
        import viser

        if viser.__version__ != VISER_VERSION:
            log.warning("viser %s installed, the viewer was written for %s", viser.__version__, VISER_VERSION)
        self.server = viser.ViserServer(host=self.host, port=self.requested_port, verbose=False)
        self.server.gui.configure_theme(control_width="large", show_logo=False, show_share_button=False,
                                        dark_mode=False, brand_color=(37, 99, 235))
        self.server.gui.main_panel.dock_right()  # the panel beside the scene, never over cafe B
        self.server.gui.main_panel.set_width(400)
        self.server.scene.set_up_direction("+z")
        self.server.initial_camera.position = CAMERA_POSITION
        self.server.initial_camera.look_at = CAMERA_LOOK_AT
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self._thread = threading.Thread(target=self._loop, name="prefnav-viewer", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self.server is not None:
            self.server.stop()
        if self._own_votes:
            self.votes.close()

    # ------------------------------------------------------------ connect

    @_guarded
    def _on_connect(self, client: "viser.ClientHandle") -> None:
        route = parse_route(websocket_path(self.server, client.client_id))
        sess = ClientSession(client=client, route=route)
        with sess.lock:
            client.scene.set_up_direction("+z")
            client.camera.position = CAMERA_POSITION
            client.camera.look_at = CAMERA_LOOK_AT
            self._build_gui(sess)
            if route.kind == "participant":
                pid = self._participant_id(route.token)
                if pid is None:
                    self._show_invalid(sess, "This link is not valid. Please use the link you were given.")
                else:
                    sess.participant_id = pid
                    self._load_next(sess)
            elif route.kind == "replay":
                self._load_replay(sess)
            else:
                self._show_invalid(sess, "Open this viewer from your study link.")
        with self._lock:
            self.sessions[client.client_id] = sess

    @_guarded
    def _on_disconnect(self, client: "viser.ClientHandle") -> None:
        with self._lock:
            sess = self.sessions.pop(client.client_id, None)
        if sess is not None:
            with sess.lock:
                sess.progress.step = sess.step

    def _participant_id(self, token: str) -> int | None:
        with self.db.read_session() as s:
            p = svc.participant_by_token(s, token)
            return None if p is None else p.id

    def _side(self, s, traj_id: int, with_w: bool = False) -> SideData:
        key = (traj_id, with_w)
        with self._lock:
            hit = self._side_cache.get(key)
            if hit is not None:
                self._side_cache.move_to_end(key)
                return hit
        row = s.get(TrajRow, traj_id)
        if row is None:
            raise LookupError(f"no trajectory {traj_id}")
        side = SideData.from_row(row, with_w)
        with self._lock:
            self._side_cache[key] = side
            while len(self._side_cache) > 64:
                self._side_cache.popitem(last=False)
        return side

    # ------------------------------------------------------------ GUI

    def _build_gui(self, sess: ClientSession) -> None:
        gui, g = sess.client.gui, sess.gui
        g["status"] = gui.add_markdown("Loading …")
        with gui.add_folder("Playback") as folder:
            g["playback"] = folder
            g["play"] = gui.add_button("Play", icon=_icon("PLAYER_PLAY"), color=(37, 99, 235))
            g["slider"] = gui.add_slider("Time (s)", min=0.0, max=1.0, step=0.15, initial_value=0.0)
            g["speed"] = gui.add_button_group("Speed: 1×", options=speed_options("1×"))
            g["clock"] = gui.add_markdown("")
        with gui.add_folder("Your judgement") as folder:
            g["vote_folder"] = folder
            g["vote_hint"] = gui.add_markdown("")
            g["vote_A"] = gui.add_button("A is better", color=SIDE_COLOR["A"], disabled=True)
            g["vote_B"] = gui.add_button("B is better", color=SIDE_COLOR["B"], disabled=True)
            # Only in a study with allow_equal (shown per pair: every pair of such a study has it).
            g["vote_equal"] = gui.add_button(EQUAL_LABEL, color=EQUAL_COLOR, disabled=True, visible=False)
        with gui.add_folder("Numbers now") as folder:
            g["numbers_folder"] = folder
            g["numbers"] = gui.add_html("")
        with gui.add_folder("Totals over time", expand_by_default=True) as folder:
            g["plots_folder"] = folder
            g["plots"] = {}
        g["message"] = gui.add_markdown("", visible=False)

        g["play"].on_click(lambda e: self._toggle_play(sess))
        g["slider"].on_update(lambda e: self._scrub(sess, e))
        g["speed"].on_click(lambda e: self._set_speed(sess, e.target.value))
        g["vote_A"].on_click(lambda e: self._vote(sess, "A"))
        g["vote_B"].on_click(lambda e: self._vote(sess, "B"))
        g["vote_equal"].on_click(lambda e: self._vote(sess, svc.EQUAL))

    def _set_visible(self, sess: ClientSession, pair_ui: bool, message: str | None) -> None:
        g = sess.gui
        for key in ("playback", "numbers_folder", "plots_folder"):
            g[key].visible = pair_ui
        g["vote_folder"].visible = pair_ui and sess.route.kind == "participant"
        g["message"].visible = message is not None
        if message is not None:
            g["message"].content = message

    def _show_invalid(self, sess: ClientSession, message: str) -> None:
        sess.mode = "invalid"
        sess.gui["status"].content = "### Cafe robot study"
        self._set_visible(sess, False, message)

    # ------------------------------------------------------------ states

    def _load_next(self, sess: ClientSession) -> None:
        """Show the participant's next pair, or the waiting / done state (holding sess.lock)."""
        sess.last_poll = time.monotonic()
        # A read session: this runs on every poll of a waiting page, and votes need the write lock.
        with self.db.read_session() as s:
            p = s.get(Participant, sess.participant_id)
            if p is None:
                self._show_invalid(sess, "This link is no longer valid.")
                return
            nxt = svc.next_for(s, p)
            if nxt["status"] != "pair":
                self._clear_pair(sess)
                self._hide_loading(sess)
                sess.mode = nxt["status"]
                done = nxt["status"] == "done"
                sess.gui["status"].content = f"### {nxt['title']}" + self._saved_line(sess)
                # The heading says the title already ("Done, thank you!" read twice).
                message = nxt["message"].removeprefix(nxt["title"]).lstrip() or nxt["message"]
                if back := nxt.get("completion_redirect"):
                    message = _link_out_of_frame(message, back)
                self._set_visible(sess, False, message + ("" if done else "\n\nYou can keep this page open."))
                # A page opened before any pair (or after the last) shows the study's layout,
                # both sides empty, rather than a blank canvas; after a pair its scene stays.
                # (Checked first: a waiting page polls, and only its first poll needs the study.)
                if sess.layout_built is None and (layout := p.study.settings.get("layout")):
                    self._build_static(sess, layout, ("A", "B"))
                return
            q = nxt["query"]
            if sess.pair is not None and sess.pair.query_id == q.id and sess.mode == "pair":
                return
            if q.shown_at is None:
                self.votes.stamp_shown(q.id)  # with the votes waiting, in one commit
            a_id, b_id = svc.sides(q)
            sides = {"A": self._side(s, a_id), "B": self._side(s, b_id)}
            settings = p.study.settings
            if q.kind == svc.VALIDATION:
                round_txt = "Final check round"
            else:
                round_txt = f"Round {q.iteration} of {settings['iterations']}"
            pair = PairData(query_id=q.id, sides=sides,
                            title=f"Pair {nxt['pair_number']} of {nxt['pairs_this_round']} this round",
                            subtitle=round_txt, watch_to_vote=bool(settings.get("watch_to_vote", True)),
                            allow_equal=bool(settings.get("allow_equal", False)))
            key = (p.id, q.id)
        with self._lock:
            progress = self.progress.setdefault(key, PairProgress())
        self._show_pair(sess, pair, progress)

    def _load_replay(self, sess: ClientSession) -> None:
        with self.db.read_session() as s:
            stored = svc.admin_token_hash(s, self.admin_token)
            if stored is None or not token_matches(sess.route.token, stored):
                self._show_invalid(sess, "Replay needs the experimenter's token: open it from the dashboard.")
                return
            try:
                sides = {name: self._side(s, tid, with_w=True) for name, tid in zip("AB", sess.route.trajectory_ids)}
            except LookupError as exc:
                self._show_invalid(sess, str(exc))
                return
        for attr, label in (("layout", "layout"), ("dt", "time step")):
            if len({getattr(sd, attr) for sd in sides.values()}) > 1:  # one scene and one clock show both sides
                shown = ", ".join(f"#{sd.trajectory_id}: {getattr(sd, attr)}" for sd in sides.values())
                self._show_invalid(sess, f"These trajectories differ in {label} ({shown}): replay them one at a time.")
                return
        ids = ", ".join(f"{n} = #{sd.trajectory_id}" for n, sd in sides.items())
        wtxt = "\n".join(f"- **{n}**: " + ", ".join(f"{nm.removeprefix('w_')} {x:.2f}{(' ' + u) if u else ''}"
                                                    for nm, x, u in zip(P.NAMES, sd.w, P.UNITS))
                         for n, sd in sides.items())
        pair = PairData(query_id=None, sides=sides, title="Replay", subtitle=f"Trajectories {ids}\n\n{wtxt}",
                        watch_to_vote=False)
        sess.mode = "replay"
        self._show_pair(sess, pair, PairProgress())

    def _clear_pair(self, sess: ClientSession) -> None:
        for h in sess.scene.pop("dynamic", []):
            h.remove()
        for h in sess.gui["plots"].values():
            h.remove()
        sess.gui["plots"] = {}
        sess.pair = None
        sess.playing = False

    def _show_loading(self, sess: ClientSession) -> None:
        """Between a vote and the next pair: a word over the empty cafes, not just empty cafes."""
        if "loading" in sess.scene or "fit_box" not in sess.scene:
            return
        x0, y0, x1, y1 = sess.scene["fit_box"]
        sess.scene["loading"] = sess.client.scene.add_label(
            "/loading", "Loading the next pair …", position=((x0 + x1) / 2, (y0 + y1) / 2, 1.5),
            anchor="center", font_screen_scale=1.6)

    def _hide_loading(self, sess: ClientSession) -> None:
        h = sess.scene.pop("loading", None)
        if h is not None:
            h.remove()

    def _show_pair(self, sess: ClientSession, pair: PairData, progress: PairProgress) -> None:
        # One atomic update: the browser never draws the half-built pair (empty cafes under the
        # new heading, plot titles wrapping in a folder whose plots have not come yet).
        with sess.client.atomic():
            self._build_pair(sess, pair, progress)

    def _build_pair(self, sess: ClientSession, pair: PairData, progress: PairProgress) -> None:
        self._hide_loading(sess)
        self._clear_pair(sess)
        sess.pair, sess.progress = pair, progress
        sess.mode = "pair" if pair.query_id is not None else "replay"
        sess.step = min(progress.step, pair.steps)
        sess.voting = False
        g = sess.gui
        g["status"].content = f"### {pair.title}\n{pair.subtitle}" + self._saved_line(sess)
        self._set_visible(sess, True, None)
        dt = pair.dt
        g["slider"].value = 0.0  # first, so the old value never exceeds the new maximum
        g["slider"].max = round(pair.steps * dt, 2)
        g["slider"].step = dt
        g["slider"].value = round(sess.step * dt, 2)
        g["speed"].label = f"Speed: {progress.speed}"
        g["speed"].options = speed_options(progress.speed)
        g["play"].label, g["play"].icon = "Play", _icon("PLAYER_PLAY")
        self._build_static(sess, pair.layout, tuple(pair.sides))
        self._build_dynamic(sess, pair)
        self._build_plots(sess, pair)
        self._update_vote_ui(sess)
        sess.dirty_frame = sess.dirty_numbers = sess.dirty_plots = True
        self._render_frame(sess)
        self._render_numbers(sess)
        self._render_plots(sess)


    # ------------------------------------------------------------ scene


    # ------------------------------------------------------------ rendering


    # ------------------------------------------------------------ callbacks


    # ------------------------------------------------------------ playback thread


