"""SPEC §6 evaluation: Table III scores and how behaviour follows w.

Everything runs with 5 agents for 500 steps, deterministic actions, and one env seed (the
same for every layout), so every controller and every w starts from the same positions with the same
waypoints and the same sensor noise (``shared_episodes``).
"""
from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from policies.policy import fixed_w_name
from sim import params as P
from sim.bank import World
from sim.layout import EVALUATION_LAYOUTS
from sim.rollout import rollout
from sim.scripted import ScriptedController
from sim.trajectory import summary
from sim.version import source_digest

N_AGENTS, STEPS = 5, 500
EVAL_SEED = 2020  #: env seed of every evaluation rollout (but the second set's and the study setting's)
RANDOM_W_SEED = 7  #: the 20 random w of the adaptation table
N_RANDOM_W = 20
#: A second, different set of random w and env seed, so that one draw cannot carry the targets.
RANDOM_W_SEED_2, EVAL_SEED_2 = 8, 2021
#: The study's own setting (SPEC §9): the cafe with 10 agents, its own random w and env seed.
STUDY_LAYOUT, STUDY_AGENTS, N_STUDY_W, STUDY_W_SEED, STUDY_SEED = "cafe", 10, 20, 9, 2022
#: The speed sweep: w_maxV on a grid, one line per Table II reward part, the other motion
#: numbers at Table II's mid. With the penalties held fixed it shows whether speed follows
#: w_maxV at all, which the 20 random w (penalties varying too) cannot separate.
SWEEP_MAX_V = np.linspace(P.LOW[P.MAX_V], P.HIGH[P.MAX_V], 8)
SWEEP_REWARD_PARTS = ("min", "mid", "max")
SWEEP_COLUMNS = ["mean_speed", "stops_per_agent", "waypoints_per_agent", "collisions_per_agent"]
#: One agent alone, so r_social is always 0: whether the policy's caution under the social
#: terms answers other agents or is a prior on w. w_stop and the social pair at Table II's
#: min and max, the motion numbers at mid.
ALONE_COLUMNS = ["mean_speed", "waypoints_per_agent", "stops_per_agent", "score"]
#: The policy issue's acceptance targets (``criteria`` checks them; the report lists each).
MIN_WINS = 7  #: of the 9 Table III cells, in each environment
MAX_COLLISIONS = 0.1  #: per agent per 500 steps, at every baseline w in every environment
SPEARMAN_TARGETS = {"maxV_vs_speed": 0.9, "maxW_vs_abs_angular": 0.8, "socialLimit_vs_t_social": 0.6}
STUDY_SPEARMAN_TARGET = 0.8  #: Spearman(w_maxV, mean speed) in the study setting
WITHIN_FIXED = 0.05  #: the adaptable policy is "competitive" with a fixed-w one within 5 % of its score
ADAPT_COLUMNS = ["mean_speed", "mean_abs_angular", "waypoints_per_agent", "stops_per_agent",
                 "collisions_per_agent", "mean_t_social", "min_t_social"]


@dataclass
class Evaluation:
    table3: dict  # env -> controller -> baseline -> score
    collisions: dict  # env -> baseline -> collisions per agent (policy)
    adaptation: list[dict]  # one row per w (physical w + measured columns)
    correlations: dict
    sweep: list[dict]  # one row per controller x reward part x w_maxV (mean over environments)
    #: env -> fixed-w policy's w name -> {"fixed", "adaptable", "scripted": score, "fixed_collisions_per_agent"}
    fixed_w: dict = field(default_factory=dict)
    alone: list[dict] = field(default_factory=list)  # one row per controller x alone_params() row (mean over environments)
    steps: int = STEPS  #: steps per rollout (fewer only in tests)
    #: ``sim.version.source_digest()`` of the simulator the rollouts ran on (None: not recorded)
    simulator: str | None = None
    #: the same measures for the scripted controller and on the second set of random w:
    #: "scripted" (first set), "second" and "scripted_second": each the correlations dict
    reference: dict = field(default_factory=dict)
    #: the study setting: "policy"/"scripted" -> rows of w and measured columns (cafe, 10 agents)
    study: dict = field(default_factory=dict)

    @classmethod
    def from_doc(cls, doc: dict, source: str = "evaluation.json") -> "Evaluation":
        """The evaluation that :func:`write_report` stored in ``evaluation.json`` (read as ``doc``;
        ``source`` names it in errors).

        Raises:
            ValueError: the file lacks a part the report needs (say, one from before the speed
                sweep or the alone rollouts), named in the message.
        """
        if not isinstance(doc, dict):
            raise ValueError(f"{source} holds no evaluation (a JSON {type(doc).__name__}, not an object)")
        missing = [k for k in ("table3", "collisions", "adaptation", "correlations", "speed_sweep", "alone",
                               "reference", "study")
                   if not doc.get(k)]
        missing += [f"correlations.{k}" for k in (*SPEARMAN_TARGETS, "maxV_vs_speed_fixed_reward", "n_social_w")
                    if k not in (doc.get("correlations") or {})]
        if missing:
            raise ValueError(f"{source} has no {', '.join(missing)}: it was written by an older prefnav evaluate; "
                             "run the evaluation again")
        return cls(table3=doc["table3"], collisions=doc["collisions"], adaptation=doc["adaptation"],
                   correlations=doc["correlations"], sweep=doc["speed_sweep"], fixed_w=doc.get("fixed_w", {}),
                   alone=doc["alone"], steps=doc.get("steps", STEPS), simulator=doc.get("simulator"),
                   reference=doc["reference"], study=doc["study"])


def sweep_params() -> tuple[list[str], np.ndarray]:
    """``(reward part per row, W)`` of the speed sweep."""
    parts, rows = [], []
    for part in SWEEP_REWARD_PARTS:
        for v in SWEEP_MAX_V:
            w = P.BASELINES[f"{part}_mid"].copy()
            w[P.MAX_V] = v
            parts.append(part)
            rows.append(w)
    return parts, np.stack(rows)


def alone_params() -> tuple[list[dict], np.ndarray]:
    """``(labels, W)`` of the alone rows: w_stop x (social terms off, at their max)."""
    labels, rows = [], []
    for stop in ("min", "max"):
        for social in ("off", "max"):
            w = P.BASELINES["mid_mid"].copy()
            w[P.STOP] = P.BASELINES[f"{stop}_mid"][P.STOP]
            w[[P.SOCIAL_LIMIT, P.SOCIAL]] = P.BASELINES["min_mid" if social == "off" else "max_mid"][[P.SOCIAL_LIMIT, P.SOCIAL]]
            labels.append({"w_stop": float(w[P.STOP]), "social_terms": social,
                           "w_socialLimit": float(w[P.SOCIAL_LIMIT]), "w_social": float(w[P.SOCIAL])})
            rows.append(w)
    return labels, np.stack(rows)


def _run(world, controller, W, steps=STEPS, n_agents=N_AGENTS, seed=EVAL_SEED):
    return [summary(t) for t in rollout(world, controller, W, n_agents=n_agents, steps=steps, seed=seed)]


def _labels(prefix: str, n: int) -> list[str]:
    return [f"{prefix}_{k:02d}" for k in range(n)]


def _rows(W, per_env: list[list[dict]], labels: list[str]) -> list[dict]:
    """One row per w, named by ``labels``: the w and each measured column, averaged over the
    environments (the smallest ``min_t_social``)."""
    rows = []
    for k, w in enumerate(W):
        row = {"w_name": labels[k], **{n: float(v) for n, v in zip(P.NAMES, w)}}
        for col in ADAPT_COLUMNS:
            vals = [env_rows[k][col] for env_rows in per_env]
            row[col] = float(np.min(vals) if col == "min_t_social" else np.mean(vals))
        rows.append(row)
    return rows


def adaptation_correlations(rows: list[dict]) -> dict:
    """The three Spearman correlations of the targets over rows of random w (socialLimit among
    the w with w_social < -0.5 only: below that the social term hardly matters)."""
    def rho(x, y):
        return float(spearmanr(x, y)[0]) if len(x) > 2 and np.ptp(x) > 0 and np.ptp(y) > 0 else float("nan")

    social = [r for r in rows if r["w_social"] < -0.5]
    return {"maxV_vs_speed": rho([r["w_maxV"] for r in rows], [r["mean_speed"] for r in rows]),
            "maxW_vs_abs_angular": rho([r["w_maxW"] for r in rows], [r["mean_abs_angular"] for r in rows]),
            "socialLimit_vs_t_social": rho([r["w_socialLimit"] for r in social], [r["mean_t_social"] for r in social]),
            "n_social_w": len(social)}


def study_setting(policy, steps: int = STEPS) -> dict:
    """The study's setting: the cafe with 10 agents, ``N_STUDY_W`` random w, policy and scripted."""
    world = World.named(STUDY_LAYOUT)
    W = P.sample(np.random.default_rng(STUDY_W_SEED), N_STUDY_W)
    out = {}
    for name, ctl in (("policy", policy), ("scripted", ScriptedController())):
        out[name] = _rows(W, [_run(world, ctl, W, steps, n_agents=STUDY_AGENTS, seed=STUDY_SEED)],
                          _labels("study", len(W)))
    return out


def study_figures(study: dict) -> dict:
    """Spearman(w_maxV, mean speed), the speed range and the stops of each controller in the study setting."""
    out = {}
    for name, rows in study.items():
        speeds = [r["mean_speed"] for r in rows]
        out[name] = {"maxV_vs_speed": adaptation_correlations(rows)["maxV_vs_speed"],
                     "speed_min": float(min(speeds)), "speed_max": float(max(speeds)),
                     "stops_per_agent_min": float(min(r["stops_per_agent"] for r in rows)),
                     "stops_per_agent_max": float(max(r["stops_per_agent"] for r in rows)),
                     "max_collisions_per_agent": float(max(r["collisions_per_agent"] for r in rows))}
    return out


def evaluate(policy, progress=None, *, fixed=(), envs=EVALUATION_LAYOUTS, steps: int = STEPS) -> Evaluation:
    """The SPEC §6 evaluation (``envs`` and ``steps`` are for tests; the report uses the defaults).

    ``fixed``: fixed-w policies, the paper's Table III comparison; each runs at its own w only,
    in the same episodes as the adaptable policy and the scripted controller at that w.
    """
    fixed_names = [fixed_w_name(f) for f in fixed]
    if any(n not in P.BASELINES for n in fixed_names) or len(set(fixed_names)) < len(fixed_names):
        raise ValueError(f"fixed: expected fixed-w policies for distinct Table II w, got {fixed_names}")
    names = list(P.BASELINES)
    W_base = np.stack([P.BASELINES[n] for n in names])
    W_rand = P.sample(np.random.default_rng(RANDOM_W_SEED), N_RANDOM_W)
    W_rand2 = P.sample(np.random.default_rng(RANDOM_W_SEED_2), N_RANDOM_W)
    W_all = np.concatenate([W_base, W_rand])
    sweep_parts, W_sweep = sweep_params()
    table3, collisions, fixed_w = {}, {}, {}
    per_env, sweep_env, alone_env, second_env, scr_rand_env, scr_second_env = [], [], [], [], [], []
    alone_labels, W_alone = alone_params()
    scripted = ScriptedController()
    for env_name in envs:
        world = World.named(env_name)
        pol = _run(world, policy, np.concatenate([W_all, W_sweep]), steps)
        pol, pol_sweep = pol[:len(W_all)], pol[len(W_all):]
        scr = _run(world, scripted, np.concatenate([W_base, W_sweep, W_rand]), steps)
        scr, scr_sweep, scr_rand = scr[:len(W_base)], scr[len(W_base):len(W_base) + len(W_sweep)], scr[len(W_base) + len(W_sweep):]
        second = _run(world, policy, W_rand2, steps, seed=EVAL_SEED_2)
        second_env.append(second)
        scr_rand_env.append(scr_rand)
        scr_second_env.append(_run(world, scripted, W_rand2, steps, seed=EVAL_SEED_2))
        table3[env_name] = {"policy": {n: s["score"] for n, s in zip(names, pol)},
                            "scripted": {n: s["score"] for n, s in zip(names, scr)}}
        # every evaluated w counts for the collision limit: the baselines and both random sets
        collisions[env_name] = {n: s["collisions_per_agent"] for n, s in zip(names, pol)}
        collisions[env_name].update({n: s["collisions_per_agent"] for n, s in zip(_labels("random", len(W_rand)), pol[len(names):])})
        collisions[env_name].update({n: s["collisions_per_agent"] for n, s in zip(_labels("second", len(W_rand2)), second)})
        if fixed:
            fixed_w[env_name] = {}
        for f, name in zip(fixed, fixed_names):
            (s,) = _run(world, f, P.parse(name)[None], steps)
            fixed_w[env_name][name] = {"fixed": s["score"], "adaptable": table3[env_name]["policy"][name],
                                       "scripted": table3[env_name]["scripted"][name],
                                       "fixed_collisions_per_agent": s["collisions_per_agent"]}
        per_env.append(pol)
        sweep_env.append({"policy": pol_sweep, "scripted": scr_sweep})
        alone_env.append({"policy": _run(world, policy, W_alone, steps, n_agents=1),
                          "scripted": _run(world, scripted, W_alone, steps, n_agents=1)})
        if progress:
            progress(env_name)
    rows = _rows(W_all, per_env, names + _labels("random", len(W_rand)))
    rand = rows[len(names):]
    corr = adaptation_correlations(rand)
    reference = {"scripted": adaptation_correlations(_rows(W_rand, scr_rand_env, _labels("random", len(W_rand)))),
                 "second": adaptation_correlations(_rows(W_rand2, second_env, _labels("second", len(W_rand2)))),
                 "scripted_second": adaptation_correlations(_rows(W_rand2, scr_second_env, _labels("second", len(W_rand2))))}
    sweep = []
    for ctl in ("policy", "scripted"):
        for k, (part, w) in enumerate(zip(sweep_parts, W_sweep)):
            row = {"controller": ctl, "reward_part": part, "w_maxV": float(w[P.MAX_V])}
            row.update({c: float(np.mean([e[ctl][k][c] for e in sweep_env])) for c in SWEEP_COLUMNS})
            sweep.append(row)
    along = {}
    for part in SWEEP_REWARD_PARTS:
        speed = [r["mean_speed"] for r in sweep if r["controller"] == "policy" and r["reward_part"] == part]
        # None (not NaN, which JSON lacks) when the speed does not move at all along the line.
        along[part] = float(spearmanr(SWEEP_MAX_V, speed)[0]) if np.ptp(speed) > 0 else None
    corr["maxV_vs_speed_fixed_reward"] = along
    alone = [{"controller": ctl, **lab, **{c: float(np.mean([e[ctl][k][c] for e in alone_env])) for c in ALONE_COLUMNS}}
             for ctl in ("policy", "scripted") for k, lab in enumerate(alone_labels)]
    study = study_setting(policy, steps)
    collisions[STUDY_LAYOUT + " (10 agents)"] = {r["w_name"]: r["collisions_per_agent"] for r in study["policy"]}
    return Evaluation(table3, collisions, rows, corr, sweep, fixed_w, alone, steps, source_digest(), reference, study)


def speed_confounds(adaptation: list[dict]) -> dict:
    """What the mean speed follows over the random w, besides w_maxV: Spearman of w_social with
    it, and of w_maxV with it within the w of weak (w_social >= -0.5) and of strong social terms.

    The issue's maxV target ranks speed over w that also vary the social terms; a policy that
    slows for strong ones fails it even when it keeps to w_maxV among w of like social terms.
    Computed from the adaptation rows, so ``--report-only`` rebuilds it. A group of fewer than
    3 w gets None.
    """
    rand = [r for r in adaptation if r["w_name"].startswith("random_")]

    def rho(rows, key):
        if len(rows) < 3:
            return None
        x, y = [r[key] for r in rows], [r["mean_speed"] for r in rows]
        return float(spearmanr(x, y)[0]) if np.ptp(x) > 0 and np.ptp(y) > 0 else None

    weak = [r for r in rand if r["w_social"] >= -0.5]
    strong = [r for r in rand if r["w_social"] < -0.5]
    return {"social_vs_speed": rho(rand, "w_social"),
            "maxV_vs_speed_weak_social": rho(weak, "w_maxV"), "n_weak_social": len(weak),
            "maxV_vs_speed_strong_social": rho(strong, "w_maxV"), "n_strong_social": len(strong)}


def wins(ev: Evaluation) -> dict[str, int]:
    """Cells per environment where the policy's score beats the scripted controller's."""
    return {env: sum(t["policy"][n] > t["scripted"][n] for n in P.BASELINES) for env, t in ev.table3.items()}


def max_collisions(ev: Evaluation) -> tuple[float, str]:
    """``(collisions per agent, "w, environment")`` of the policy's worst cell over every evaluated w
    (where: "" when no cell has any)."""
    worst, env, name = max((c, env, n) for env, by_w in ev.collisions.items() for n, c in by_w.items())
    return worst, (f"{name}, {env}" if worst > 0 else "")


def criteria(ev: Evaluation) -> list[dict]:
    """The acceptance targets, each ``{"name", "value", "target", "met", "where"}``, in the issue's
    order: Table III wins in each evaluation layout (one not evaluated is not met), the
    collision limit (per agent per ``ev.steps`` steps: the issue's 500 unless a test shortened
    it), the three Spearman correlations."""
    won = wins(ev)
    rows = [{"name": f"Table III wins, {env}", "value": won.get(env), "target": f">= {MIN_WINS}/9",
             "met": won.get(env, -1) >= MIN_WINS, "where": "" if env in won else "not evaluated"}
            for env in EVALUATION_LAYOUTS]
    worst, where = max_collisions(ev)
    rows.append({"name": "max collisions per agent", "value": worst, "target": f"<= {MAX_COLLISIONS}",
                 "met": worst <= MAX_COLLISIONS, "where": where})
    for label, corr in (("", ev.correlations), (", second set", ev.reference.get("second", {}))):
        for key, target in SPEARMAN_TARGETS.items():
            value = corr.get(key, float("nan"))
            rows.append({"name": f"Spearman {key}{label}", "value": value, "target": f">= {target}",
                         "met": bool(np.isfinite(value) and value >= target), "where": ""})
    if ev.study:
        f = study_figures(ev.study)
        pol, scr = f["policy"], f["scripted"]
        rows.append({"name": "Spearman maxV_vs_speed, study setting", "value": pol["maxV_vs_speed"],
                     "target": f">= {STUDY_SPEARMAN_TARGET}", "where": f"{STUDY_LAYOUT}, {STUDY_AGENTS} agents",
                     "met": bool(np.isfinite(pol["maxV_vs_speed"]) and pol["maxV_vs_speed"] >= STUDY_SPEARMAN_TARGET)})
        rows.append({"name": "mean speed range, study setting", "value": round(pol["speed_max"] - pol["speed_min"], 3),
                     "target": f"> scripted's {scr['speed_max'] - scr['speed_min']:.3f} "
                               f"({scr['speed_min']:.2f}-{scr['speed_max']:.2f} m/s)",
                     "where": f"{pol['speed_min']:.2f}-{pol['speed_max']:.2f} m/s",
                     "met": pol["speed_max"] - pol["speed_min"] > scr["speed_max"] - scr["speed_min"]})
    names = sorted({n for by_w in ev.fixed_w.values() for n in by_w})
    for name in names:
        cells = [(env, by_w[name]) for env, by_w in ev.fixed_w.items() if name in by_w]
        short = [env for env, r in cells if r["adaptable"] < r["fixed"] - WITHIN_FIXED * abs(r["fixed"])]
        rows.append({"name": f"competitive with fixed-w {name}", "value": len(cells) - len(short),
                     "target": f"within {WITHIN_FIXED:.0%} in all {len(cells)}", "met": not short,
                     "where": ("short in " + ", ".join(short)) if short else ""})
    return rows


def criterion_label(criterion: dict) -> str:
    """A criterion's name with where it was measured, for reports and the CLI."""
    return criterion["name"] + (f" ({criterion['where']})" if criterion["where"] else "")


def _cell(value) -> str:
    return "—" if value is None else f"{value:.3f}" if isinstance(value, float) else str(value)


def write_report(ev: Evaluation, out: Path, title: str = "adaptable policy") -> None:
    out.mkdir(parents=True, exist_ok=True)
    names = list(P.BASELINES)
    w = wins(ev)
    with (out / "table3.csv").open("w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["environment", "controller", *names])
        for env, t in ev.table3.items():
            for ctl in ("policy", "scripted"):
                wr.writerow([env, ctl, *[f"{t[ctl][n]:.2f}" for n in names]])
    _write_rows(out / "adaptation.csv", ev.adaptation)
    max_coll, coll_where = max_collisions(ev)
    crit = criteria(ev)
    lines = [f"# Evaluation of the {title}", "",
             f"{N_AGENTS} agents, {ev.steps} steps, deterministic actions, env seed {EVAL_SEED} "
             "(same starts, waypoints and noise for every controller and w); simulator "
             + (f"`{ev.simulator}` (digest of sim/*.py)." if ev.simulator else "digest not recorded."), "",
             f"## Acceptance targets: {sum(c['met'] for c in crit)} of {len(crit)} met", "",
             "| target | value | needed | met |", "|---|---|---|---|"]
    lines += [f"| {criterion_label(c)} | {_cell(c['value'])} | {c['target']} | {'yes' if c['met'] else 'no'} |" for c in crit]
    lines += ["", "## Table III: score (sum of all agents' rewards), policy / scripted controller", "",
             "| environment | " + " | ".join(names) + " | policy wins |",
             "|---" * (len(names) + 2) + "|"]
    for env, t in ev.table3.items():
        cells = [f"{'**' if t['policy'][n] > t['scripted'][n] else ''}{t['policy'][n]:.1f}"
                 f"{'**' if t['policy'][n] > t['scripted'][n] else ''} / {t['scripted'][n]:.1f}" for n in names]
        lines.append(f"| {env} | " + " | ".join(cells) + f" | {w[env]}/9 |")
    lines += ["", f"Largest collisions per agent per {ev.steps} steps at an evaluated w (policy): {max_coll:.2f}"
              + (f" ({coll_where}; the adaptation table below averages the environments)" if coll_where else ""), "",
              "## Adaptation: measured behaviour against w (mean over the four environments)", "",
              "| w | " + " | ".join(["maxV", "maxW", "socialLimit", "social"] + ADAPT_COLUMNS) + " |",
              "|---" * (5 + len(ADAPT_COLUMNS)) + "|"]
    for r in ev.adaptation:
        lines.append(f"| {r['w_name']} | {r['w_maxV']:.2f} | {r['w_maxW']:.2f} | {r['w_socialLimit']:.2f} | {r['w_social']:.2f} | "
                     + " | ".join(f"{r[c]:.2f}" for c in ADAPT_COLUMNS) + " |")
    c = ev.correlations
    conf = speed_confounds(ev.adaptation)
    ref = ev.reference
    lines += ["", f"## Spearman correlations over the 20 random w (seed {RANDOM_W_SEED}, env seed {EVAL_SEED}) and a second set "
              f"(seed {RANDOM_W_SEED_2}, env seed {EVAL_SEED_2})", "",
              "The scripted controller's values are the attainable reference.", "",
              "| correlation | target | policy | scripted | policy, second set | scripted, second set |",
              "|---|---|---|---|---|---|"]
    for key, label in (("maxV_vs_speed", "w_maxV vs mean speed"), ("maxW_vs_abs_angular", "w_maxW vs mean |omega|"),
                       ("socialLimit_vs_t_social", "w_socialLimit vs mean t_social (w_social < -0.5)")):
        vals = [c.get(key), ref.get("scripted", {}).get(key), ref.get("second", {}).get(key),
                ref.get("scripted_second", {}).get(key)]
        lines.append(f"| {label} | >= {SPEARMAN_TARGETS[key]} | " + " | ".join(_cell(v) for v in vals) + " |")
    lines += [""]
    if ev.study:
        f = study_figures(ev.study)
        lines += [f"## The study setting: {STUDY_LAYOUT}, {STUDY_AGENTS} agents, {N_STUDY_W} random w (seed {STUDY_W_SEED}, "
                  f"env seed {STUDY_SEED})", "",
                  "| controller | Spearman(w_maxV, mean speed) | mean speeds (m/s) | stops per agent | max collisions per agent |",
                  "|---|---|---|---|---|"]
        for name in ("policy", "scripted"):
            g = f[name]
            lines.append(f"| {name} | {_cell(g['maxV_vs_speed'])} | {g['speed_min']:.2f}-{g['speed_max']:.2f} | "
                         f"{g['stops_per_agent_min']:.0f}-{g['stops_per_agent_max']:.0f} | {g['max_collisions_per_agent']:.2f} |")
        lines += [""]
    lines += [
              "What the mean speed follows over the same 20 w (not targets): "
              f"w_social {_cell(conf['social_vs_speed'])} (positive: faster where w_social is nearer 0); "
              f"w_maxV among the {conf['n_weak_social']} w with w_social >= -0.5 "
              f"{_cell(conf['maxV_vs_speed_weak_social'])}, among the {conf['n_strong_social']} with "
              f"w_social < -0.5 {_cell(conf['maxV_vs_speed_strong_social'])}.", "",
              "## Speed sweep: w_maxV on a grid with the penalties held fixed", "",
              "The reward part of Table II (w_stop, w_socialLimit, w_social) is fixed per line, the other "
              f"motion numbers are Table II's mid; mean over the {len(ev.table3)} environments. Mean speed, "
              "policy / scripted controller (stops per agent in brackets):", "",
              "| w_maxV | " + " | ".join(f"reward {p}" for p in SWEEP_REWARD_PARTS) + " |",
              "|---" * (1 + len(SWEEP_REWARD_PARTS)) + "|"]
    by = {(r["controller"], r["reward_part"], round(r["w_maxV"], 6)): r for r in ev.sweep}
    for v in SWEEP_MAX_V:
        cells = []
        for part in SWEEP_REWARD_PARTS:
            a, b = by[("policy", part, round(float(v), 6))], by[("scripted", part, round(float(v), 6))]
            cells.append(f"{a['mean_speed']:.2f} ({a['stops_per_agent']:.1f}) / {b['mean_speed']:.2f} ({b['stops_per_agent']:.1f})")
        lines.append(f"| {v:.2f} | " + " | ".join(cells) + " |")
    fixed = c["maxV_vs_speed_fixed_reward"]
    lines += ["", "Spearman(w_maxV, policy's mean speed) along each line: "
              + ", ".join(f"reward {p} " + ("— (constant speed)" if fixed[p] is None else f"{fixed[p]:.3f}")
                          for p in SWEEP_REWARD_PARTS), ""]
    doc = {"title": title, "steps": ev.steps, "simulator": ev.simulator, "criteria": crit, "table3": ev.table3, "wins": w, "collisions": ev.collisions, "correlations": c,
           "reference": ev.reference, "study": ev.study,
           "speed_confounds": conf, "adaptation": ev.adaptation, "speed_sweep": ev.sweep, "alone": ev.alone}
    lines += _alone_section(ev)
    _write_rows(out / "alone.csv", ev.alone)
    fixed_csv = out / "fixed_w.csv"
    fixed_csv.unlink(missing_ok=True)  # a report without the comparison leaves none from an earlier run
    if ev.fixed_w:
        lines += _fixed_w_section(ev)
        doc["fixed_w"] = ev.fixed_w
        cols = ("adaptable", "fixed", "scripted", "fixed_collisions_per_agent")
        with fixed_csv.open("w", newline="") as f:
            wr = csv.writer(f)
            wr.writerow(["environment", "w", *cols])
            for env, by_w in ev.fixed_w.items():
                for name, r in by_w.items():
                    wr.writerow([env, name, *(f"{r[k]:.2f}" for k in cols)])
    (out / "evaluation.md").write_text("\n".join(lines))
    (out / "evaluation.json").write_text(json.dumps(doc, indent=1))
    _write_rows(out / "speed_sweep.csv", ev.sweep)
    _figure(ev, out / "evaluation.png")
    _sweep_figure(ev, out / "speed_sweep.png")


def _write_rows(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(rows[0]))
        wr.writeheader()
        wr.writerows(rows)


def _alone_section(ev: Evaluation) -> list[str]:
    lines = ["## Alone: one agent, so the social terms never cost anything", "",
             f"One agent for {ev.steps} steps in each environment (env seed {EVAL_SEED}), motion numbers at "
             "Table II's mid; w_stop and the social pair (w_socialLimit, w_social) at Table II's min and max. "
             "Nobody is near, so r_social is 0 whatever w says: a controller that slows down when the social "
             "terms are on is acting on w, not on what it sees. Mean over the environments, policy / scripted:", "",
             "| w_stop | social terms | " + " | ".join(ALONE_COLUMNS) + " |", "|---" * (2 + len(ALONE_COLUMNS)) + "|"]
    pol = [r for r in ev.alone if r["controller"] == "policy"]
    scr = [r for r in ev.alone if r["controller"] == "scripted"]
    for a, b in zip(pol, scr):
        social = "off (0 s, 0)" if a["social_terms"] == "off" else f"max ({a['w_socialLimit']:.0f} s, {a['w_social']:.0f})"
        lines.append(f"| {a['w_stop']:.2f} | {social} | " + " | ".join(f"{a[c]:.2f} / {b[c]:.2f}" for c in ALONE_COLUMNS) + " |")
    return lines + [""]


def _bold(x: float, on: bool) -> str:
    return f"**{x:.1f}**" if on else f"{x:.1f}"


def _fixed_w_section(ev: Evaluation) -> list[str]:
    lines = ["## Adaptable against fixed-w policies (the paper's Table III comparison)", "",
             "Each fixed-w policy was trained by the same code at one Table II w only (`prefnav train --fixed`); "
             "the adaptable policy and the scripted controller run at that w in the same episodes. "
             "Score (sum of all agents' rewards); bold: the higher of the two policies (both on a tie).", "",
             "| environment | w | adaptable | fixed-w | scripted | fixed-w collisions per agent |",
             "|---|---|---|---|---|---|"]
    for env, by_w in ev.fixed_w.items():
        for name, r in by_w.items():
            a, f = r["adaptable"], r["fixed"]
            lines.append(f"| {env} | {name} | {_bold(a, a >= f)} | {_bold(f, f >= a)} | {r['scripted']:.1f} | "
                         f"{r['fixed_collisions_per_agent']:.2f} |")
    n = sum(r["adaptable"] >= r["fixed"] for by_w in ev.fixed_w.values() for r in by_w.values())
    total = sum(len(by_w) for by_w in ev.fixed_w.values())
    return lines + ["", f"The adaptable policy scores at least the fixed-w policy in {n} of {total} cells.", ""]


def _figure(ev: Evaluation, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(P.BASELINES)
    fig, axes = plt.subplots(2, 4, figsize=(17, 7.5))
    x = np.arange(len(names))
    for ax, (env, t) in zip(axes[0], ev.table3.items()):
        ax.bar(x - 0.2, [t["policy"][n] for n in names], 0.4, label="adaptable policy")
        ax.bar(x + 0.2, [t["scripted"][n] for n in names], 0.4, label="scripted")
        by_w = ev.fixed_w.get(env, {})
        if by_w:
            ax.scatter([names.index(n) - 0.2 for n in by_w], [r["fixed"] for r in by_w.values()], marker="*",
                       s=90, c="k", zorder=3, label="fixed-w policy at its w")
        ax.set_xticks(x, names, rotation=60, fontsize=7)
        ax.set_title(f"{env}: score")
        ax.axhline(0, c="k", lw=0.5)
    axes[0][0].legend(fontsize=7)
    rand = ev.adaptation[len(names):]
    pairs = [("w_maxV", "mean_speed", "max speed w_maxV (m/s)", "mean speed (m/s)"),
             ("w_maxW", "mean_abs_angular", "w_maxW (rad/s)", "mean |omega| (rad/s)"),
             ("w_socialLimit", "mean_t_social", "w_socialLimit (s), w_social < -0.5", "mean t_social (s)"),
             ("w_stop", "stops_per_agent", "w_stop", "stops per agent")]
    for ax, (a, b, la, lb) in zip(axes[1], pairs):
        rows = [r for r in rand if r["w_social"] < -0.5] if a == "w_socialLimit" else rand
        ax.scatter([r[a] for r in rows], [r[b] for r in rows])
        ax.set_xlabel(la)
        ax.set_ylabel(lb)
        ax.grid(alpha=0.3)
    fig.suptitle("Table III scores (top) and adaptation to w over 20 random parameters (bottom)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _sweep_figure(ev: Evaluation, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for k, part in enumerate(SWEEP_REWARD_PARTS):
        for ctl, style in (("policy", "-o"), ("scripted", ":s")):
            rows = [r for r in ev.sweep if r["controller"] == ctl and r["reward_part"] == part]
            x = [r["w_maxV"] for r in rows]
            axes[0].plot(x, [r["mean_speed"] for r in rows], style, color=f"C{k}", ms=4,
                         label=f"{ctl}, reward {part}")
            axes[1].plot(x, [r["stops_per_agent"] for r in rows], style, color=f"C{k}", ms=4)
    lim = [SWEEP_MAX_V[0], SWEEP_MAX_V[-1]]
    axes[0].plot(lim, lim, color="0.6", lw=0.8, label="mean speed = w_maxV")
    axes[0].set_ylabel("mean speed (m/s)")
    axes[1].set_ylabel("emergency stops per agent")
    for ax in axes:
        ax.set_xlabel("w_maxV (m/s); other motion numbers Table II mid")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Speed sweep, mean over {', '.join(ev.table3)} ({N_AGENTS} agents, env seed {EVAL_SEED})")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
