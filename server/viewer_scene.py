"""The 3D scene and its overlays: the two cafes side by side, the camera fitted to them, the robots,
trails and speed labels of each frame, the panel's numbers and the cumulative plots.
"""
from __future__ import annotations

import math
import time

import numpy as np

from server.viewer_geometry import WALL_HEIGHT, _quat_z, cafe_meshes, fit_camera, screen_axes, view_direction
from server.viewer_numbers import SIDE_HEX, labels_apart, numbers_html, speed_text
from server.viewer_state import CAMERA_ELEVATION_DEG, CAMERA_FOV, ClientSession, FIT_MARGINS, FIT_POSITIONS_KEPT, FLOOR_COLOR, GAP, KIND_COLOR, LABEL_GAP_M, LABEL_SLACK_M, PairData, SIDE_COLOR, STOP_COLOR, TITLE_Z, TRAIL_STEPS, _guarded


class SceneMixin:
    """The scene part of :class:`server.viewer.StudyViewer` (its sessions, scene handles and lock)."""

    @staticmethod
    def _view(layout_name: str) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
        """The camera's direction (scene to camera) for a layout, where each side's cafe goes
        (``(x, y)`` offsets: B to the right of A on screen, :data:`GAP` apart), and the floor
        direction leading away from the camera (the cafes' titles stand beyond their far wall)."""
        layout, _ = cafe_meshes(layout_name)
        x0, y0, x1, y1 = layout.bounds
        direction = view_direction(layout.bounds, CAMERA_ELEVATION_DEG)
        f, r, _ = screen_axes(direction)
        across = abs(r[0]) * (x1 - x0) + abs(r[1]) * (y1 - y0)  # the cafe's width on screen
        away = f[:2] / np.linalg.norm(f[:2])
        return direction, {"A": np.zeros(2), "B": (across + GAP) * r[:2]}, away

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
        direction, offsets, away = self._view(name)
        centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        half_depth = 0.5 * (abs(away[0]) * (x1 - x0) + abs(away[1]) * (y1 - y0))
        title_xy = centre + (half_depth + 0.4) * away  # beyond the far wall
        handles, corners, titles = [], [], []
        for side, off in offsets.items():
            if side not in sides:
                continue
            root = f"/{side}"
            handles.append(scene.add_frame(root, position=(off[0], off[1], 0.0), show_axes=False))
            handles.append(scene.add_box(f"{root}/floor", color=FLOOR_COLOR[side],
                                         dimensions=(x1 - x0 + 0.2, y1 - y0 + 0.2, 0.04),
                                         position=(centre[0], centre[1], -0.02),
                                         cast_shadow=False, receive_shadow=False))
            for kind, (v, f) in meshes.items():
                handles.append(scene.add_mesh_simple(f"{root}/{kind}", v, f, color=KIND_COLOR.get(kind, (160, 160, 160)),
                                                     flat_shading=True, cast_shadow=False, receive_shadow=False))
            handles.append(scene.add_label(f"{root}/title", f"Robots {side}", position=(*title_xy, TITLE_Z),
                                           anchor="bottom-center", font_screen_scale=2.2))
            corners += [(x + off[0], y + off[1], z) for x in (x0 - 0.1, x1 + 0.1) for y in (y0 - 0.1, y1 + 0.1)
                        for z in (0.0, WALL_HEIGHT + 0.3)]  # the floor, and the tallest furniture's height
            titles.append((title_xy[0] + off[0], title_xy[1] + off[1], TITLE_Z))
        sess.scene["static"] = handles
        sess.scene["static_sides"] = sides
        sess.layout_built = name
        offs = np.array([off for side, off in offsets.items() if side in sides])
        sess.scene["fit_box"] = (x0 + offs[:, 0].min(), y0 + offs[:, 1].min(), x1 + offs[:, 0].max(), y1 + offs[:, 1].max())
        sess.scene["fit_points"] = np.array(corners + titles)
        sess.scene["fit_direction"] = direction
        self._fit_camera(sess)

    def _fit_camera(self, sess: ClientSession) -> None:
        """Frame the cafes (``sess.scene["fit_points"]``) in this client's canvas, as large as
        its shape allows (:func:`server.viewer_geometry.fit_camera`).

        The canvas shrinks once the docked panel appears, and a window may be resized, so the
        view is fitted again when the camera reports a new aspect, as long as the participant has
        not moved the camera. Every position a fit sent counts as not moved: a browser whose canvas
        changes twice in quick succession reports the second size with the camera it had before
        the first refit reached it, and taking that for a participant's drag left the view fitted
        to the first size (CI caught it at 1920 x 1080).
        """
        cam = sess.client.camera
        if "fit_hooked" not in sess.scene:
            cam.on_update(lambda c: self._refit(sess))
            sess.scene["fit_hooked"] = True
        try:
            aspect = float(cam.aspect)
        except Exception:  # noqa: BLE001 - no camera message yet: keep the default view
            return
        if not aspect > 0:
            return
        cam.fov = CAMERA_FOV
        position, look_at = fit_camera(sess.scene["fit_points"], sess.scene["fit_direction"], CAMERA_FOV,
                                       aspect, FIT_MARGINS)
        cam.position = tuple(position)  # (moving the position also moves look_at)
        cam.look_at = tuple(look_at)
        sent = sess.scene.get("fit_sent", [])[-(FIT_POSITIONS_KEPT - 1):]
        sess.scene["fit_sent"] = [*sent, np.array(cam.position, dtype=float)]
        sess.scene["fit"] = aspect

    @_guarded
    def _refit(self, sess: ClientSession) -> None:
        aspect = sess.scene.get("fit")
        if aspect is None or "fit_points" not in sess.scene:
            return
        cam = sess.client.camera
        if abs(float(cam.aspect) - aspect) < 0.02 * aspect:
            return
        at = np.asarray(cam.position, dtype=float)
        if min(np.linalg.norm(at - pos) for pos in sess.scene["fit_sent"]) > 0.05:
            return  # the participant moved the camera: leave it
        with sess.lock:
            self._fit_camera(sess)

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
