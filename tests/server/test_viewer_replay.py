"""The experimenter's replay (``/dashboard/replay?t=ID,ID``) over a real websocket (viser's
protocol) on a real SQLite file: a pair of one study plays; two trajectories that cannot share
one scene (different layouts) are refused with the reason, and nothing of them is drawn."""
from __future__ import annotations

import asyncio

import pytest

viser = pytest.importorskip("viser")
websockets = pytest.importorskip("websockets")

from sqlalchemy import select  # noqa: E402

from server import services as svc  # noqa: E402
from server.models import Query  # noqa: E402
from server.render import Renderer  # noqa: E402
from server.viewer import StudyViewer  # noqa: E402
from server.worker import Worker  # noqa: E402
from tests.server.conftest import TINY_STUDY  # noqa: E402
from tests.viser_client import SceneReader, camera  # noqa: E402

ADMIN = "replay-admin-token"


async def _until(viewer: StudyViewer, path: str, marker: str) -> tuple[set[str], list[str]]:
    """Scene node names and markdown texts sent until a text containing ``marker``, and what
    was in flight after it (the text comes before the scene is built)."""
    async with websockets.connect(f"ws://127.0.0.1:{viewer.port}{path}",
                                  subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
        await ws.send(camera())
        seen = SceneReader(ws)
        await seen.until_text(marker)
        await seen.settle()
    return seen.names, seen.texts


def test_replay_plays_a_pair_and_refuses_trajectories_of_two_layouts(migrated_db):
    db = migrated_db
    ids = {}
    for layout in ("cafe", "structured"):
        with db.session() as s:
            study, _ = svc.create_study(s, layout, ["ann"], **{**TINY_STUDY, "layout": layout, "controller": "scripted"})
            sid = study.id
        assert Worker(db, Renderer("scripted")).run_one()
        with db.read_session() as r:
            q = r.scalars(select(Query).where(Query.study_id == sid).order_by(Query.index)).first()
            ids[layout] = (q.traj1_id, q.traj2_id)
    viewer = StudyViewer(db, notify=lambda: None, port=0, admin_token=ADMIN).start()
    try:
        a, b = ids["cafe"]
        names, _ = asyncio.run(_until(viewer, f"/replay/{ADMIN}/{a}/{b}", f"Trajectories A = #{a}, B = #{b}"))
        mixed = (ids["cafe"][0], ids["structured"][0])
        refused_names, texts = asyncio.run(_until(viewer, f"/replay/{ADMIN}/{mixed[0]}/{mixed[1]}", "replay them one at a time"))
    finally:
        viewer.stop()
    assert any(n.startswith("/A/robots") for n in names) and any(n.startswith("/B/robots") for n in names), sorted(names)
    assert {"/A/title", "/B/title"} <= names, sorted(names)  # "Robots A", "Robots B" over their cafes
    assert any(f"These trajectories differ in layout (#{mixed[0]}: cafe, #{mixed[1]}: structured)" in t
               for t in texts), texts
    assert not any("/robots" in n for n in refused_names), sorted(refused_names)
