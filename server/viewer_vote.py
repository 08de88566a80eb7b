"""The judgement: the vote buttons (on once both runs were watched to the end), the vote itself
through the server's vote writer as the REST API's, and the confirmation before the next pair.
"""
from __future__ import annotations

import time
import uuid

from server.errors import ServiceError
from server.models import Participant
from server.viewer_state import CONFIRM_S, ClientSession, _guarded, choice_text, log


class VoteMixin:
    """The vote part of :class:`server.viewer.StudyViewer` (its sessions, scene handles and lock)."""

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
                with self.db.read_session() as r:
                    p = r.get(Participant, sess.participant_id)
                # With the REST API's votes waiting, in one commit; the writer wakes the worker.
                self.votes.cast(p, qid, choice, request_id)
                # committed: the vote is acknowledged only now
                sess.saved_vote = choice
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
