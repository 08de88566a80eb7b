"""Playback: play/pause, the time slider, the speed buttons, and the one thread that advances every
client's clock and draws its frames at FPS (numbers and plots at their own lower rates).
"""
from __future__ import annotations

import time

import numpy as np

from server.viewer_numbers import SPEEDS, SPEED_MARK, speed_options
from server.viewer_state import ClientSession, FPS, MAX_FRAME_GAP_S, MIN_IDLE, NUMBERS_HZ, PLOT_HZ, POLL_S, _guarded, _icon, log


class PlaybackMixin:
    """The playback part of :class:`server.viewer.StudyViewer` (its sessions, scene handles and lock)."""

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
