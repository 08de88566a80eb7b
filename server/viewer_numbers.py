"""What the viewer's panel and labels say: the SPEC §9 overlay numbers of a step, speed
texts, the speed buttons, and which robots keep their speed label when they bunch up. Pure
functions of a side's arrays; :mod:`server.viewer` sends them."""
from __future__ import annotations

import html
from typing import TYPE_CHECKING

import numpy as np

from sim.env import T_SOCIAL_MAX

if TYPE_CHECKING:
    from server.viewer import SideData

SPEEDS = {"1×": 1.0, "2×": 2.0, "4×": 4.0}
SPEED_MARK = " ✓"  #: after the chosen speed's button: viser's button group highlights none
SIDE_HEX = {"A": "#2563eb", "B": "#ea580c"}


def _num(x: float, digits: int = 1) -> str:
    """``-1234.5 -> '−1,235'``: thousands separated, one decimal below 100, a real minus sign;
    a value that rounds to zero reads ``0.0``, never ``−0.0`` (a robot at rest is not reversing)."""
    s = f"{x:,.0f}" if abs(x) >= 100 else f"{x:.{digits}f}"
    if s.startswith("-") and not s.strip("-0.,"):
        s = s[1:]
    return s.replace("-", "−")


def speed_text(v: float, digits: int = 1) -> str:
    """A speed label: ``'0.8 m/s'``, ``'−0.3 m/s'`` when reversing."""
    return f"{_num(v, digits)} m/s"


def numbers_at(side: SideData, k: int) -> dict[str, str]:
    """The overlay numbers of step ``k`` (0-based; ``k < 0`` is before the first step)."""
    if k < 0:
        return {"speed": "—", "r_stop": "0", "t_social": "—", "cum_waypointDist": "0.0", "cum_stop": "0",
                "cum_socialTimeScore": "0.0"}
    k = min(k, side.steps - 1)
    stopped = int(side.stopped[k].sum())
    t_min = float(side.t_social[k].min())
    t_txt = f"≥ {T_SOCIAL_MAX:.0f} s" if t_min >= T_SOCIAL_MAX - 1e-6 else f"{t_min:.1f} s"
    return {
        "speed": speed_text(float(side.v[k].mean()), 2),
        "r_stop": _num(-stopped, 0) + (f" ({stopped} stopped)" if stopped else ""),
        "t_social": t_txt,
        "cum_waypointDist": _num(float(side.cum["cum_waypointDist"][k]), 1),
        "cum_stop": _num(float(side.cum["cum_stop"][k]), 0),
        "cum_socialTimeScore": _num(float(side.cum["cum_socialTimeScore"][k]), 1),
    }


ROWS = (
    ("speed", "Average speed", "o_velocity, mean of the robots"),
    ("r_stop", "Stopped robots now", "r_stop, −1 per robot stopped or bumping"),
    ("t_social", "Shortest time to collision", "t_social, smallest of the robots"),
    ("cum_waypointDist", "Total progress", "Σ r_waypointDist so far, higher is faster"),
    ("cum_stop", "Total stops", "Σ r_stop so far"),
    ("cum_socialTimeScore", "Total closeness", "Σ r_socialTimeScore so far, 0 is best"),
)


def numbers_html(sides: dict[str, SideData], k: int) -> str:
    vals = {name: numbers_at(s, k) for name, s in sides.items()}
    head = "".join(f'<th style="color:{SIDE_HEX[n]};text-align:right;padding:2px 6px">{n}</th>' for n in vals)
    rows = []
    for key, label, hint in ROWS:
        cells = "".join(f'<td style="text-align:right;padding:2px 6px;font-variant-numeric:tabular-nums;'
                        f'white-space:nowrap">{html.escape(v[key])}</td>' for v in vals.values())
        rows.append(f'<tr title="{html.escape(hint)}"><td style="padding:2px 4px">{label}'
                    f'<div style="font-size:0.72em;opacity:0.65">{html.escape(hint)}</div></td>{cells}</tr>')
    return ('<table style="width:100%;border-collapse:collapse;font-size:0.85em">'
            f'<tr><th></th>{head}</tr>{"".join(rows)}</table>')


def speed_options(chosen: str) -> tuple[str, ...]:
    """The speed buttons, the chosen one marked."""
    return tuple(name + (SPEED_MARK if name == chosen else "") for name in SPEEDS)


def labels_apart(xy: np.ndarray, gap: float) -> np.ndarray:
    """Which of the robots at ``xy`` ``(N, 2)`` keep their speed label: in index order, a robot
    within ``gap`` of one already labelled goes without (bunched at the counter, labels piled up
    into an unreadable stack)."""
    keep = np.zeros(len(xy), dtype=bool)
    for i in range(len(xy)):
        kept = xy[keep]
        keep[i] = not len(kept) or bool(np.min(np.hypot(*(kept - xy[i]).T)) >= gap)
    return keep
