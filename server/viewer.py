"""The participant viewer: a viser server beside the API, one scene and GUI per browser.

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
never by client id. Votes go through :func:`server.services.cast_vote` in a database session,
exactly like ``POST /api/me/votes``, then wake the worker.

Parts: :mod:`server.viewer_geometry` (meshes of a layout and the robot), :mod:`server.viewer_numbers`
(the panel's numbers, speed texts and buttons, which speed labels show); this module keeps the
connections, the per-client scene and panel, playback and votes, which share one session lock.

viser runs GUI callbacks on a thread pool and only prints their exceptions (STYLE.md 9): every
callback here takes the session lock and logs its own failures.
"""
from __future__ import annotations

import functools
import logging
import math
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np

from server import services as svc
from server.errors import ServiceError
from server.models import Participant
from server.models import Trajectory as TrajRow
from server.security import token_matches
from server.viewer_geometry import (ROBOT_HEIGHT, WALL_HEIGHT, _extrude, _merge, _quat_z,  # noqa: F401
                                    _robot_mesh, cafe_meshes)
from server.viewer_numbers import (ROWS, SIDE_HEX, SPEED_MARK, SPEEDS, _num, labels_apart,  # noqa: F401
                                   numbers_at, numbers_html, speed_options, speed_text)
from sim import params as P
from sim.trajectory import Trajectory, overlay_series

if TYPE_CHECKING:  # viser is imported lazily: the API runs without the viewer too
    import viser

    from server.db import Database

log = logging.getLogger("prefnav.viewer")

VISER_VERSION = "1.1.1"  #: pinned in pyproject.toml; page and server must match exactly
FPS = 15.0  #: robot pose updates per second while playing
NUMBERS_HZ = 4.0  #: overlay numbers, speed labels, slider
PLOT_HZ = 1.0  #: cumulative time series
POLL_S = 3.0  #: how often a waiting participant's state is checked
CONFIRM_S = 1.2  #: how long the vote confirmation shows before the next pair
TRAIL_STEPS = 12  #: trail length in steps (1.8 s)
LABEL_SLACK_M = 0.05  #: while playing, a speed label follows its robot once this far behind (each move is a message)
MIN_IDLE = 0.2  #: the playback thread rests at least this share of a frame period, even when behind
#: A frame later than this (an overloaded or stalled server) plays only this much time: after a
#: stall the robots pick up where they were instead of jumping ahead, so at most this much
#: playback between two drawn frames counts as watched.
MAX_FRAME_GAP_S = 0.5
GAP = 3.0  #: metres between the two cafes
CAMERA_POSITION = (15.5, -8.0, 15.0)  #: before the scene is fitted to the client's canvas
CAMERA_LOOK_AT = (15.5, 4.4, 0.0)
CAMERA_DIRECTION = np.array([0.0, -0.56, 0.83]) / math.hypot(0.56, 0.83)  #: from the entrance side, 56° up
LABEL_GAP_M = 0.6  #: a speed label is dropped while its robot is this close to one whose label shows
SIDE_COLOR = {"A": (37, 99, 235), "B": (234, 88, 12)}
STOP_COLOR = (220, 38, 38)
KIND_COLOR = {"table": (196, 160, 120), "chair": (140, 105, 80), "counter": (110, 116, 140),
              "door": (150, 120, 90), "wall": (200, 204, 212)}
EQUAL_LABEL = "About equal"
EQUAL_COLOR = (100, 116, 139)


def choice_text(choice: str) -> str:
    """A stored choice as the participant's button said it."""
    return EQUAL_LABEL if choice == svc.EQUAL else f"{choice} is better"


FLOOR_COLOR = {"A": (233, 238, 247), "B": (247, 238, 230)}


# ---------------------------------------------------------------- who is connecting

def websocket_path(server: "viser.ViserServer", client_id: int) -> str | None:
    """The request path (with any query) of a client's websocket, e.g. ``/<token>``.

    viser 1.1 has no public API for it: its websocket server keeps each live
    ``websockets`` connection in ``_live_connections[client_id]``, whose ``request.path``
    is the path the browser asked for. Guarded by ``tests/server/test_viewer.py``.
    """
    conns = getattr(server._websock_server, "_live_connections", None)
    conn = None if conns is None else conns.get(client_id)
    request = getattr(conn, "request", None)
    return getattr(request, "path", None)


@dataclass(frozen=True)
class Route:
    kind: str  #: participant | replay | invalid
    token: str = ""
    trajectory_ids: tuple[int, ...] = ()


def parse_route(path: str | None) -> Route:
    """``/<token>`` or ``/replay/<admin token>/<id>[/<id>]``; anything else is invalid."""
    if not path:
        return Route("invalid")
    parts = [p for p in path.partition("?")[0].split("/") if p]
    if len(parts) == 1 and parts[0] != "replay":
        return Route("participant", parts[0])
    if len(parts) in (3, 4) and parts[0] == "replay" and all(p.isdigit() for p in parts[2:]):
        return Route("replay", parts[1], tuple(int(p) for p in parts[2:]))
    return Route("invalid")


# ---------------------------------------------------------------- data of a side

@dataclass
class SideData:
    """What one side of a pair shows: motion and SPEC §9 overlay numbers, as arrays."""

    trajectory_id: int
    layout: str
    dt: float
    poses: np.ndarray  # (T+1, N, 3)
    v: np.ndarray  # (T, N) m/s
    stopped: np.ndarray  # (T, N) bool, stop or collision
    t_social: np.ndarray  # (T, N) s
    cum: dict[str, np.ndarray]  # (T,) cum_waypointDist, cum_stop, cum_socialTimeScore
    w: list[float] | None = None  # shown only in the experimenter's replay

    @property
    def steps(self) -> int:
        return int(self.v.shape[0])

    @property
    def n_agents(self) -> int:
        return int(self.v.shape[1])

    @classmethod
    def from_row(cls, row: TrajRow, with_w: bool = False) -> "SideData":
        traj = Trajectory.from_bytes(row.data)
        ov = overlay_series(traj)
        return cls(trajectory_id=row.id, layout=traj.layout, dt=float(traj.dt),
                   poses=np.asarray(traj.poses, dtype=np.float64), v=ov["v"], stopped=ov["r_stop"] < 0,
                   t_social=ov["t_social"],
                   cum={k: ov[k] for k in ("cum_waypointDist", "cum_stop", "cum_socialTimeScore")},
                   w=[float(x) for x in row.w] if with_w else None)


@dataclass
class PairData:
    query_id: int | None  # None in a replay
    sides: dict[str, SideData]
    title: str
    subtitle: str
    watch_to_vote: bool = True
    allow_equal: bool = False  #: a third button, "About equal"

    @property
    def steps(self) -> int:
        return max(s.steps for s in self.sides.values())

    # Both sides share one layout and one time step: a query's two runs are rendered together,
    # and a replay of trajectories that differ in either is refused (``StudyViewer._load_replay``).
    @property
    def layout(self) -> str:
        return next(iter(self.sides.values())).layout

    @property
    def dt(self) -> float:
        return next(iter(self.sides.values())).dt


@dataclass
class PairProgress:
    """Per participant and query: what a reload resumes (position, speed, watched frontier)."""

    step: float = 0.0
    watched: float = 0.0
    speed: str = "1×"


# ---------------------------------------------------------------- one browser

@dataclass
class ClientSession:
    """State of one connected browser (one viser client)."""

    client: "viser.ClientHandle"
    route: Route
    participant_id: int | None = None
    mode: str = "init"  #: init | pair | waiting | done | confirm | invalid | replay
    pair: PairData | None = None
    progress: PairProgress = field(default_factory=PairProgress)
    playing: bool = False
    step: float = 0.0
    last_poll: float = 0.0
    confirm_until: float = 0.0
    voting: bool = False
    saved_vote: str | None = None  #: the choice of this client's last stored vote, echoed on the next screen
    dirty_frame: bool = True
    dirty_numbers: bool = True
    dirty_plots: bool = True
    last_numbers: float = 0.0
    last_plots: float = 0.0
    layout_built: str | None = None
    gui: dict = field(default_factory=dict)
    scene: dict = field(default_factory=dict)
    last_colors: dict = field(default_factory=dict)
    lock: threading.RLock = field(default_factory=threading.RLock)

    @property
    def can_vote(self) -> bool:
        if self.pair is None or self.pair.query_id is None or self.mode != "pair" or self.voting:
            return False
        return (not self.pair.watch_to_vote) or self.progress.watched >= self.pair.steps - 1e-6


def _guarded(fn: Callable) -> Callable:
    """viser only prints callback exceptions; log them with the context."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except Exception:  # noqa: BLE001 - a viewer callback must never die silently
            log.exception("viewer callback %s failed", fn.__name__)
            return None

    return wrapper


class StudyViewer:
    """The viser server of the study: builds each client's scene and GUI and plays them back."""

    def __init__(self, db: "Database", notify: Callable[[], None], host: str = "127.0.0.1", port: int = 8080,
                 admin_token: str | None = None):
        self.db, self.notify, self.host, self.requested_port = db, notify, host, port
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
                with self.db.session() as w:
                    svc.mark_shown(w, q.id)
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

    @staticmethod
    def _saved_line(sess: ClientSession) -> str:
        # The "Thank you!" screen lasts CONFIRM_S; whoever looked away (or a slow browser) still
        # sees on the next screen that the vote was kept.
        if sess.saved_vote is None:
            return ""
        return f"\n\n✓ Your vote on the last pair, **{choice_text(sess.saved_vote)}**, is saved."

    def _update_vote_ui(self, sess: ClientSession) -> None:
        g, pair = sess.gui, sess.pair
        if pair is None or pair.query_id is None:
            return
        ok = sess.can_vote
        g["vote_A"].disabled = g["vote_B"].disabled = g["vote_equal"].disabled = not ok
        g["vote_equal"].visible = pair.allow_equal
        if sess.voting:
            g["vote_hint"].content = "Saving your vote …"
        elif ok:
            g["vote_hint"].content = "Which robots behave better **for a cafe**? You can replay before voting."
        else:
            g["vote_hint"].content = "Press **Play** and watch both runs to the end; then the buttons turn on."

    # ------------------------------------------------------------ scene

    @staticmethod
    def _offsets(layout_name: str) -> dict[str, float]:
        layout, _ = cafe_meshes(layout_name)
        x0, _, x1, _ = layout.bounds
        return {"A": 0.0, "B": (x1 - x0) + GAP}

    def _build_static(self, sess: ClientSession, name: str, sides: tuple[str, ...]) -> None:
        """The floors, walls and furniture of layout ``name`` for ``sides`` (kept while unchanged)."""
        if sess.layout_built == name and len(sess.scene.get("static", [])) and \
                sess.scene.get("static_sides") == sides:
            return
        for h in sess.scene.pop("static", []):
            h.remove()
        scene = sess.client.scene
        layout, meshes = cafe_meshes(name)
        x0, y0, x1, y1 = layout.bounds
        handles = []
        for side, off in self._offsets(name).items():
            if side not in sides:
                continue
            root = f"/{side}"
            handles.append(scene.add_frame(root, position=(off, 0.0, 0.0), show_axes=False))
            handles.append(scene.add_box(f"{root}/floor", color=FLOOR_COLOR[side],
                                         dimensions=(x1 - x0 + 0.2, y1 - y0 + 0.2, 0.04),
                                         position=((x0 + x1) / 2, (y0 + y1) / 2, -0.02),
                                         cast_shadow=False, receive_shadow=False))
            for kind, (v, f) in meshes.items():
                handles.append(scene.add_mesh_simple(f"{root}/{kind}", v, f, color=KIND_COLOR.get(kind, (160, 160, 160)),
                                                     flat_shading=True, cast_shadow=False, receive_shadow=False))
            handles.append(scene.add_label(f"{root}/title", f"Robots {side}", position=((x0 + x1) / 2, y1 + 0.4, 1.2),
                                           anchor="bottom-center", font_screen_scale=2.2))
        sess.scene["static"] = handles
        sess.scene["static_sides"] = sides
        sess.layout_built = name
        offs = [off for side, off in self._offsets(name).items() if side in sides]
        self._fit_camera(sess, (x0 + min(offs), y0, x1 + max(offs), y1))

    def _fit_camera(self, sess: ClientSession, box: tuple[float, float, float, float]) -> None:
        """Frame the floor box ``(x0, y0, x1, y1)`` in this client's canvas (its aspect and fov).

        The canvas shrinks once the docked panel appears, so the view is fitted again when the
        camera reports a new aspect, as long as the participant has not moved the camera.
        """
        cam = sess.client.camera
        if "fit_box" not in sess.scene:
            cam.on_update(lambda c: self._refit(sess))
        sess.scene["fit_box"] = box
        try:
            aspect, fov = float(cam.aspect), float(cam.fov)
        except Exception:  # noqa: BLE001 - no camera message yet: keep the default view
            return
        if not (aspect > 0 and 0 < fov < math.pi):
            return
        x0, y0, x1, y1 = box
        half_w = 0.5 * (x1 - x0) + 1.0
        half_h = 0.5 * ((y1 - y0) * CAMERA_DIRECTION[2] + 2.0)  # floor depth as seen from above, plus labels
        t = math.tan(fov / 2)
        # The near (entrance) edge is closer to the camera than the centre, so it looks wider.
        near_gain = 0.5 * (y1 - y0) * math.hypot(CAMERA_DIRECTION[0], CAMERA_DIRECTION[1])
        dist = max(half_w / (t * aspect) + near_gain, half_h / t) * 1.03
        look = np.array([(x0 + x1) / 2, (y0 + y1) / 2 - 0.2, 0.0])
        cam.position = tuple(look + dist * CAMERA_DIRECTION)  # (moving the position also moves look_at)
        cam.look_at = tuple(look)
        sess.scene["fit"] = (aspect, np.array(cam.position, dtype=float))

    @_guarded
    def _refit(self, sess: ClientSession) -> None:
        fit = sess.scene.get("fit")
        if fit is None or "fit_box" not in sess.scene:
            return
        aspect, pos = fit
        cam = sess.client.camera
        if abs(float(cam.aspect) - aspect) < 0.02 * aspect:
            return
        if np.linalg.norm(np.asarray(cam.position, dtype=float) - pos) > 0.05:
            return  # the participant moved the camera: leave it
        with sess.lock:
            self._fit_camera(sess, sess.scene["fit_box"])

    def _build_dynamic(self, sess: ClientSession, pair: PairData) -> None:
        scene = sess.client.scene
        v, f = self._robot
        handles, robots, trails, labels, label_xy = [], {}, {}, {}, {}
        for side, sd in pair.sides.items():
            n = sd.n_agents
            pose = sd.poses[0]
            robots[side] = scene.add_batched_meshes_simple(
                f"/{side}/robots", v, f, batched_wxyzs=_quat_z(pose[:, 2]),
                batched_positions=np.c_[pose[:, :2], np.zeros(n)],
                batched_colors=np.tile(SIDE_COLOR[side], (n, 1)), flat_shading=True, lod="off",
                cast_shadow=False, receive_shadow=False)
            trails[side] = scene.add_line_segments(
                f"/{side}/trails", np.zeros((n * TRAIL_STEPS, 2, 3), dtype=np.float32),
                colors=tuple(int(0.55 * c + 0.45 * 255) for c in SIDE_COLOR[side]), thickness=0.06)
            labels[side] = [scene.add_label(f"/{side}/speed/{i}", "", position=(pose[i, 0], pose[i, 1], 0.45),
                                            anchor="bottom-center", font_screen_scale=0.75) for i in range(n)]
            label_xy[side] = pose[:, :2].astype(np.float64)  # where each label was last placed
            handles += [robots[side], trails[side], *labels[side]]
            sess.last_colors[side] = None
        sess.scene.update(dynamic=handles, robots=robots, trails=trails, labels=labels, label_xy=label_xy)

    def _build_plots(self, sess: ClientSession, pair: PairData) -> None:
        gui = sess.client.gui
        series = [{"label": "t (s)"}] + [{"label": side, "stroke": SIDE_HEX[side], "width": 2}
                                          for side in pair.sides]
        plots = {}
        with sess.gui["plots_folder"]:
            for key, title in (("cum_waypointDist", "Total progress (Σ r_waypointDist)"),
                               ("cum_stop", "Total stops (Σ r_stop)"),
                               ("cum_socialTimeScore", "Total closeness (Σ r_socialTimeScore)")):
                empty = tuple(np.zeros(1) for _ in range(len(pair.sides) + 1))
                # The time axis spans the whole run from the start, so it is not zoomed onto the
                # first points; the top padding keeps the highest tick label inside the plot.
                plots[key] = gui.add_uplot(data=empty, series=tuple(series), title=title, height=140,
                                           scales={"x": {"time": False, "auto": False,
                                                         "range": [0.0, round(pair.steps * pair.dt, 2)]}},
                                           padding=(12, 8, 0, 0),
                                           legend={"show": False}, cursor={"show": False})
        sess.gui["plots"] = plots

    # ------------------------------------------------------------ rendering

    def _render_frame(self, sess: ClientSession) -> None:
        pair = sess.pair
        if pair is None:
            return
        s = sess.step
        with sess.client.atomic():
            for side, sd in pair.sides.items():
                T = sd.steps
                sc = min(s, T)
                i0 = int(math.floor(sc))
                i1 = min(i0 + 1, T)
                frac = sc - i0
                p0, p1 = sd.poses[i0], sd.poses[i1]
                xy = p0[:, :2] + frac * (p1[:, :2] - p0[:, :2])
                dth = np.angle(np.exp(1j * (p1[:, 2] - p0[:, 2])))
                th = p0[:, 2] + frac * dth
                robots = sess.scene["robots"][side]
                robots.batched_positions = np.c_[xy, np.zeros(len(xy))].astype(np.float32)
                robots.batched_wxyzs = _quat_z(th).astype(np.float32)
                k = min(max(int(round(sc)) - 1, 0), T - 1)
                stopped = sd.stopped[k] if sc >= 1 else np.zeros(sd.n_agents, bool)
                key = stopped.tobytes()
                if sess.last_colors.get(side) != key:
                    colors = np.where(stopped[:, None], np.array(STOP_COLOR), np.array(SIDE_COLOR[side]))
                    robots.batched_colors = colors.astype(np.uint8)
                    sess.last_colors[side] = key
                idx = np.clip(np.arange(i0 - TRAIL_STEPS + 1, i0 + 1), 0, T)
                pts = sd.poses[idx, :, :2]  # (K, N, 2)
                pts = np.concatenate([pts, xy[None]], axis=0)
                seg = np.stack([pts[:-1], pts[1:]], axis=2)  # (K, N, 2, 2)
                seg = np.concatenate([seg, np.full(seg.shape[:-1] + (1,), 0.03)], axis=-1)
                sess.scene["trails"][side].points = seg.reshape(-1, 2, 3).astype(np.float32)
                placed = sess.scene["label_xy"][side]
                # At rest (paused, ended, scrubbed) every label goes exactly onto its robot.
                slack = LABEL_SLACK_M if sess.playing else 1e-9
                behind = np.flatnonzero(np.hypot(*(xy - placed).T) >= slack)
                labels = sess.scene["labels"][side]
                for i in behind:
                    labels[i].position = (float(xy[i, 0]), float(xy[i, 1]), 0.45)
                placed[behind] = xy[behind]
        sess.dirty_frame = False

    def _render_numbers(self, sess: ClientSession) -> None:
        pair = sess.pair
        if pair is None:
            return
        g = sess.gui
        k = int(round(sess.step)) - 1
        g["numbers"].content = numbers_html(pair.sides, k)
        dt = pair.dt
        g["clock"].content = f"**{sess.step * dt:.1f} s** of {pair.steps * dt:.1f} s · step {int(round(sess.step))} of {pair.steps}"
        g["slider"].value = round(sess.step * dt, 2)  # our own updates are ignored by _scrub
        for side, sd in pair.sides.items():
            kk = min(max(k, 0), sd.steps - 1)
            shown = labels_apart(sess.scene["label_xy"][side], LABEL_GAP_M)
            for i, lab in enumerate(sess.scene["labels"][side]):
                text = "" if k < 0 or not shown[i] else speed_text(float(sd.v[kk, i]))
                if lab.text != text:
                    lab.text = text
        if pair.query_id is not None and not sess.can_vote and not sess.voting:
            pct = int(100 * min(sess.progress.watched, pair.steps) / max(pair.steps, 1))
            g["vote_hint"].content = ("Press **Play** and watch both runs to the end; then the buttons turn on."
                                      + (f" Watched so far: {pct}%." if pct else ""))
        sess.dirty_numbers = False
        sess.last_numbers = time.monotonic()

    def _render_plots(self, sess: ClientSession) -> None:
        pair = sess.pair
        if pair is None or not sess.gui["plots"]:
            return
        dt = pair.dt
        # Step k shows the totals after k steps; step 0 is the start, every total 0 (a first
        # point at one step in read as "0.0" beside a plot that had moved already).
        k = int(round(sess.step))
        x = np.arange(0, k + 1, dtype=np.float64) * dt
        for key, plot in sess.gui["plots"].items():
            ys = []
            for sd in pair.sides.values():
                y = np.concatenate([[0.0], sd.cum[key][: min(k, sd.steps)]])
                ys.append(np.pad(y, (0, k + 1 - len(y)), mode="edge").astype(np.float64))
            plot.data = (x, *ys)
        sess.dirty_plots = False
        sess.last_plots = time.monotonic()

    # ------------------------------------------------------------ callbacks

    @_guarded
    def _toggle_play(self, sess: ClientSession) -> None:
        with sess.lock:
            if sess.pair is None:
                return
            if sess.playing:
                sess.playing = False
            else:
                if sess.step >= sess.pair.steps - 1e-6:
                    sess.step = 0.0
                sess.playing = True
            g = sess.gui
            g["play"].label = "Pause" if sess.playing else "Play"
            g["play"].icon = _icon("PLAYER_PAUSE" if sess.playing else "PLAYER_PLAY")
            sess.dirty_frame = sess.dirty_numbers = sess.dirty_plots = True

    @_guarded
    def _scrub(self, sess: ClientSession, event) -> None:
        if event.client is None:  # our own slider updates during playback
            return
        with sess.lock:
            if sess.pair is None:
                return
            dt = sess.pair.dt
            sess.step = float(np.clip(event.target.value / dt, 0, sess.pair.steps))
            sess.progress.step = sess.step
            sess.dirty_frame = sess.dirty_numbers = sess.dirty_plots = True

    @_guarded
    def _set_speed(self, sess: ClientSession, value: str) -> None:
        value = value.removesuffix(SPEED_MARK)  # the chosen button, pressed again
        with sess.lock:
            if value in SPEEDS:
                sess.progress.speed = value
                sess.gui["speed"].label = f"Speed: {value}"
                sess.gui["speed"].options = speed_options(value)

    @_guarded
    def _vote(self, sess: ClientSession, choice: str) -> None:
        with sess.lock:
            if not sess.can_vote:
                return
            sess.voting = True
            sess.playing = False
            self._update_vote_ui(sess)
            qid = sess.pair.query_id
            request_id = f"viser-{qid}-{choice}-{uuid.uuid4().hex[:16]}"
            try:
                with self.db.session() as s:
                    p = s.get(Participant, sess.participant_id)
                    svc.cast_vote(s, p, qid, choice, request_id)
                # committed: the vote is acknowledged only now (before the notification, which
                # only wakes the worker and must not cost the acknowledgement if it fails)
                sess.saved_vote = choice
                try:
                    self.notify()
                except Exception:  # noqa: BLE001 - the worker also polls; the vote is stored
                    log.exception("could not wake the worker after the vote on query %s", qid)
                text = f"### Thank you!\nYour vote **{choice_text(choice)}** is saved. The next pair comes in a moment …"
            except ServiceError as exc:
                log.info("vote on query %s not stored: %s", qid, exc.message)
                text = f"### This pair is already answered\n{exc.message}"
                sess.saved_vote = None
            with self._lock:
                self.progress.pop((sess.participant_id, qid), None)
            self._clear_pair(sess)
            self._show_loading(sess)
            sess.mode = "confirm"
            sess.confirm_until = time.monotonic() + CONFIRM_S
            sess.gui["status"].content = text
            self._set_visible(sess, False, None)
            sess.voting = False

    # ------------------------------------------------------------ playback thread

    def _loop(self) -> None:
        period = 1.0 / FPS
        last = due = time.monotonic()
        # Frames are due at a fixed rate: waiting a whole period after each pass would make
        # every client slower by the time all the others take. Behind schedule, it still rests
        # a little: the API and viser's sending share the GIL with it.
        while not self._stop.wait(max(MIN_IDLE * period, due - time.monotonic())):
            now = time.monotonic()
            elapsed, last = now - last, now
            due = max(due + period, now)  # behind schedule: never burst to catch up
            with self._lock:
                sessions = list(self.sessions.values())
            for sess in sessions:
                try:
                    self._tick(sess, now, elapsed)
                except Exception:  # noqa: BLE001 - one broken client must not stop the others
                    log.exception("viewer tick failed for client %s", sess.client.client_id)

    def _tick(self, sess: ClientSession, now: float, elapsed: float) -> None:
        if not sess.lock.acquire(blocking=False):
            return  # a callback is busy with this client; next tick
        try:
            if sess.mode == "confirm" and now >= sess.confirm_until:
                self._load_next(sess)
                return
            if sess.mode == "waiting" and now - sess.last_poll >= POLL_S:
                self._load_next(sess)
                return
            pair = sess.pair
            if pair is None:
                return
            if sess.playing:
                dt = pair.dt
                was_ok = sess.can_vote
                sess.step, sess.progress.watched = advance_playback(
                    sess.step, sess.progress.watched, elapsed, SPEEDS[sess.progress.speed], dt, pair.steps)
                if sess.can_vote != was_ok:
                    self._update_vote_ui(sess)
                sess.progress.step = sess.step
                if sess.step >= pair.steps:
                    sess.playing = False
                    sess.gui["play"].label, sess.gui["play"].icon = "Play again", _icon("PLAYER_PLAY")
                    sess.dirty_numbers = sess.dirty_plots = True
                sess.dirty_frame = True
            if sess.dirty_frame:
                self._render_frame(sess)
            if sess.dirty_numbers or (sess.playing and now - sess.last_numbers >= 1.0 / NUMBERS_HZ):
                self._render_numbers(sess)
            if sess.dirty_plots or (sess.playing and now - sess.last_plots >= 1.0 / PLOT_HZ):
                self._render_plots(sess)
        finally:
            sess.lock.release()


def advance_playback(step: float, watched: float, elapsed: float, speed: float, dt: float,
                     steps: int) -> tuple[float, float]:
    """The step after ``elapsed`` s of playback at ``speed`` (at most :data:`MAX_FRAME_GAP_S` of
    it), and how far the run has now been watched: continuous playback from within a step of
    what was watched extends it; playing on from a point scrubbed ahead does not."""
    new = min(float(steps), step + speed * min(elapsed, MAX_FRAME_GAP_S) / dt)
    return new, (max(watched, new) if step <= watched + 1.0 else watched)


def _icon(name: str):
    import viser

    return getattr(viser.Icon, name)

