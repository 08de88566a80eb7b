"""The tables of experiments/dry_run/README.md from results.json (``crowd.py``'s output).

    .venv/bin/python -m experiments.dry_run.report [results.json]
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _share(fig: dict) -> str:
    return "-" if not fig["of"] else f"{fig['rate']:.0%} ({fig['same']} of {fig['of']})"


def _kn(v: dict) -> str:
    if not v or not v.get("n"):
        return "-"
    ci = f", 95% CI {v['ci95'][0]:.0%}-{v['ci95'][1]:.0%}" if v.get("ci95") else ""
    return f"{v['k']} of {v['n']} ({v['k'] / v['n']:.0%}{ci})"


def _wilson(v: dict) -> dict:
    """``v`` with its Wilson 95% interval, as the server computes the validation's."""
    from scipy.stats import binomtest

    ci = binomtest(v["k"], v["n"]).proportion_ci(confidence_level=0.95, method="wilson")
    return {**v, "ci95": [float(ci.low), float(ci.high)]}


def tables(res: dict) -> str:
    lines = []
    for arm, a in res["arms"].items():
        lines += [f"**Arm {arm}** (study {a['study_id']}, {a['run_s']:.0f} s"
                  + (f"; p4 excluded after its votes of round {a['excluded_in_round']}" if a["excluded_in_round"] else "")
                  + ")", "",
                  "| participant | kind | votes | attention passed / of | flagged | self-consistency | "
                  "agreement with the model | median time to judge | excluded | validation: w_best won |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for p in a["participants"]:
            at, t = p["attention"], p["median_judge_s"]
            lines.append(f"| {p['name']} | {p['kind']} | {p['votes']} | {at['passed']} / {at['of']} | "
                         f"{'**yes**' if at['flagged'] else 'no'} | {_share(p['self_consistency'])} | "
                         f"{_share(p['model_agreement'])} | {'-' if t is None else f'{t:.2f} s'} | "
                         f"{'yes' if p['excluded'] else 'no'} | {p['validation']['k']} of {p['validation']['n']} |")
        ag = a["agreement"]
        alpha = "undefined" if ag["alpha"] is None else f"{ag['alpha']:.2f}"
        ci = "" if ag["ci95"] is None else f", 95% CI [{ag['ci95'][0]:.2f}, {ag['ci95'][1]:.2f}]"
        v = a["validation"]
        lines += ["", f"- Krippendorff's alpha between participants: {alpha}{ci}, over {ag['units']} pairs "
                      "judged by more than one",
                  f"- validation, everyone: {_kn(v)}",
                  f"- validation, `included` (server): {_kn(v['included']) + ' without ' + ', '.join(v['included']['excluded']) if 'included' in v else '- (nobody excluded)'}",
                  f"- validation, careful bots p0-p3 (from the export): {_kn(_wilson(a['validation_careful']))}",
                  f"- D_preference after each training: {', '.join(str(r['preferences_fitted']) for r in a['rounds'])}",
                  ""]
    d = res["decision"]
    r = d["careful_validation_rate"]
    lines += [f"**Decision: {'PASS' if d['passed'] else 'FAIL'}.** p4 flagged in both arms: "
              f"{'yes' if d['random_bot_flagged_in_both_arms'] else 'no'}; no careful bot flagged: "
              f"{'yes' if d['no_careful_bot_flagged'] else 'no'}; careful participants' validation rate "
              f"B {r['B']:.0%} >= A {r['A']:.0%}: {'yes' if d['B_at_least_A'] else 'no'}."]
    return "\n".join(lines)


if __name__ == "__main__":
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "results.json"
    print(tables(json.loads(path.read_text())))
