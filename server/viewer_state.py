"""What the participant viewer's parts share: its constants, the route a client connects on,
the pair and session state of each connected client, and the lock-taking callback guard."""
from __future__ import annotations

import functools
import logging
import math
import threading
from dataclasses import dataclass, field
from typing import Callable, TYPE_CHECKING

import numpy as np

from server import services as svc
from server.models import Trajectory as TrajRow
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
#: The view: from a cafe's -x side (its longer side leads away, so the cafes side by side fit a
#: landscape canvas; ``viewer_geometry.view_direction``), this far above the floor, with this
#: vertical field of view (viser's default of 75° stretches the near edge); the fit keeps these
#: shares of the canvas free (top, right, bottom, left), the top for the "Robots A" titles.
CAMERA_ELEVATION_DEG = 70.0
CAMERA_FOV = math.radians(45.0)
FIT_MARGINS = (0.08, 0.02, 0.03, 0.02)
#: camera positions the fit sent that a browser may still report as its own (a few resizes' worth)
FIT_POSITIONS_KEPT = 8
CAMERA_POSITION = (-2.2, -1.5, 25.7)  #: before the scene is fitted to the client's canvas (the cafes' fit at 1000 x 813 px)
CAMERA_LOOK_AT = (7.2, -1.5, 0.0)
TITLE_Z = 1.2  #: metres above the floor of the "Robots A" / "Robots B" titles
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


def _icon(name: str):
    import viser

    return getattr(viser.Icon, name)
