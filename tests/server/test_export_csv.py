"""The CSV export opens in a spreadsheet as text, never as formulas (issue 30, item 5)."""
from __future__ import annotations

import csv
import io

from sqlalchemy import select

from server import services as svc
from server.api import csv_cell
from server.models import Query
from server.render import Renderer
from server.worker import Worker
from tests.server.conftest import ADMIN, TINY_STUDY, bearer
from tests.server.inproc import app_client

HOSTILE_IDS = ['=HYPERLINK("http://evil.example","click")', "+1+cmd|' /C calc'!A0", "-2+3", "@SUM(A1:A9)"]


def test_no_text_cell_of_the_csv_export_starts_a_formula(tmp_path):
    with app_client(tmp_path) as client:
        db = client.app.state.db
        with db.session() as s:
            study, tokens = svc.create_study(s, "=study", ["=ann", "@bob"], **TINY_STUDY)
            sid = study.id
        assert Worker(db, Renderer("scripted")).run_one()
        with db.session() as s:
            svc.start_iteration(s, sid)
        ids = iter(HOSTILE_IDS)
        for _, tok in tokens:
            with db.read_session() as r:
                me = svc.participant_by_token(r, tok)
                mine = r.scalars(select(Query.id).where(Query.participant_id == me.id).order_by(Query.index)).all()
            for qid in mine:
                with db.read_session() as r, db.session() as w:
                    me = svc.participant_by_token(r, tok)
                    svc.mark_shown(w, qid)
                    svc.cast_vote(w, me, qid, "A", next(ids))
        r = client.get(f"/api/studies/{sid}/export?format=csv", headers=bearer(ADMIN))
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
        rows = list(csv.DictReader(io.StringIO(r.text)))
        assert len(rows) == 4
        for row in rows:
            for col, cell in row.items():
                assert not cell.startswith(("=", "+", "-", "@", "\t", "\r")) or _number(cell), (col, cell)
        assert sorted(row["request_id"] for row in rows) == sorted("'" + i for i in HOSTILE_IDS)
        assert sorted({row["participant"] for row in rows}) == ["'=ann", "'@bob"]
        for row in rows:  # the numbers stay numbers
            assert all(_number(row[c]) for c in row if c.startswith("w_") or c in ("query_id", "env_seed"))
        # The JSON export is data, not a sheet: it keeps what was sent.
        votes = client.get(f"/api/studies/{sid}/export", headers=bearer(ADMIN)).json()["votes"]
        assert sorted(v["request_id"] for v in votes) == sorted(HOSTILE_IDS)


def _number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def test_tab_and_carriage_return_starts_are_neutralised_too():
    # The API refuses control characters in names and request ids; the rule holds anyway.
    assert csv_cell("\t=1") == "'\t=1" and csv_cell("\r=1") == "'\r=1"
    assert csv_cell("plain") == "plain" and csv_cell(-0.5) == -0.5 and csv_cell(None) is None
