"""Dry run of issue 31 (experiments/dry_run/PLAN.md): 4 careful bots and 1 inattentive one in a
study with attention checks, repeats and pairs of others, run twice on a real ``prefnav serve``
over HTTP: arm A excludes nobody, arm B excludes a participant as soon as the reliability route
flags them. Writes ``results.json`` beside this file (or ``--out``).

    nice -n 19 .venv/bin/python -m experiments.dry_run.crowd            # both arms
    nice -n 19 .venv/bin/python -m experiments.dry_run.crowd --probe    # one round, and a projection

The server runs the scripted controller (the reliability machinery is under test, and the
machine's cores are kept for other work), without the viewer, on a fresh temporary SQLite
directory, with its worker as a process beside it, as ``prefnav serve`` deploys it.
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
ADMIN = "dry-run-admin-" + uuid.uuid4().hex
H = {"Authorization": f"Bearer {ADMIN}"}
NAMES = ["p0", "p1", "p2", "p3", "p4"]
KINDS = ["cafe"] * 4 + ["random"]
CAREFUL = NAMES[:4]
INATTENTIVE = "p4"
NOISE = 0.3
STUDY_SEED = 31


def study_body(name: str, steps: int, iterations: int, optimizer: dict) -> dict:
    return {"name": name, "participants": NAMES, "layout": "cafe", "agents": 10, "steps": steps,
            "iterations": iterations, "pairs_per_participant": 2, "validation_per_participant": 6,
            "attention_rate": 0.25, "attention_fail_share": 0.34, "repeat_share": 0.25, "shared_share": 0.3,
            "allow_equal": False, "seed": STUDY_SEED, "controller": "scripted", "optimizer": optimizer}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``prefnav serve`` on a fresh data directory (its worker a process beside it), rendering with
    ``controller`` (``scripted`` or ``policy``, the shipped checkpoint)."""

    def __init__(self, data_dir: Path, controller: str = "scripted"):
        self.port = _free_port()
        self.auth = H["Authorization"]
        self.url = f"http://127.0.0.1:{self.port}"
        env = {**os.environ, "PREFNAV_DATA_DIR": str(data_dir), "PREFNAV_ADMIN_TOKEN": ADMIN,
               "PREFNAV_CONTROLLER": controller, "PREFNAV_VISER_ENABLED": "false", "PREFNAV_HOST": "127.0.0.1",
               "PREFNAV_PORT": str(self.port), "PREFNAV_WORKER_POLL_S": "0.2", "OMP_NUM_THREADS": "1"}
        env.pop("PREFNAV_DATABASE_URL", None)
        self.log = data_dir / "server.log"
        self.proc = subprocess.Popen([sys.executable, "-m", "prefnav_cli", "serve"], env=env, cwd=ROOT,
                                     stdout=open(self.log, "ab"), stderr=subprocess.STDOUT)
        deadline = time.time() + 120
        while time.time() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the server stopped:\n{self.log.read_text()[-3000:]}")
            try:
                if httpx.get(self.url + "/api/health", timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.5)
        self.stop()
        raise RuntimeError("the server did not answer within 120 s")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()  # serve stops its worker on the way out
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def _get(http, path: str) -> dict:
    r = http.get(path, headers=H)
    r.raise_for_status()
    return r.json()


def _post(http, path: str, body: dict | None = None) -> dict:
    r = http.post(path, headers=H, json=body)
    if not r.is_success:
        raise RuntimeError(f"POST {path}: HTTP {r.status_code} {r.text}")
    return r.json()


def wait_for(http, sid: int, pred, what: str, timeout: float = 900) -> dict:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        st = _get(http, f"/api/studies/{sid}")
        if st["job"] and st["job"]["status"] == "failed":
            raise RuntimeError(f"study {sid}: {st['job']['kind']} job failed: {st['job']['error']}")
        if pred(st):
            return st
        time.sleep(0.5)
    raise TimeoutError(f"study {sid}: still not {what} after {timeout:.0f} s")


def run_bots(url: str, sid: int, tokens: list[str], who: list[str], noise: float, seed: int) -> int:
    """``prefnav bots --until round`` for ``tokens`` (``who``: its ``--crowd``/``--utility``
    options), as an experimenter runs it; returns the votes cast. A command, not an import:
    experiments/ sits below prefnav_cli in the import rule of tests/test_layering.py."""
    cmd = [sys.executable, "-m", "prefnav_cli", "bots", "--study", str(sid), "--url", url,
           "--tokens", ",".join(tokens), *who, "--noise", str(noise), "--until", "round", "--seed", str(seed)]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    if done.returncode != 0:
        raise RuntimeError(f"prefnav bots failed ({done.returncode}): {done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])["votes"]


def vote(url: str, sid: int, tokens: dict, names: list[str], seed: int) -> int:
    """The bots of ``names`` answer every pair they have now, each of its kind in :data:`KINDS`."""
    kinds = [KINDS[NAMES.index(n)] for n in names]
    crowd = ",".join(f"{kinds.count(k)}:{k}" for k in dict.fromkeys(kinds))
    return run_bots(url, sid, [tokens[n] for n in names], ["--crowd", crowd], NOISE, seed)


def by_name(rel: dict) -> dict:
    return {p["name"]: p for p in rel["participants"]}


def validation_of(export: dict, names: list[str]) -> dict:
    """k of n of the validation votes of ``names``, from the export: a win when w_winner is w_best."""
    w_best = np.asarray(export["study"]["w_best"])
    votes = [v for v in export["votes"] if v["kind"] == "validation" and v["participant"] in names]
    decisive = [v for v in votes if v["w_winner"] is not None]
    k = sum(bool(np.allclose(v["w_winner"], w_best)) for v in decisive)
    return {"k": k, "n": len(decisive), "rate": k / len(decisive) if decisive else None, "total": len(votes)}


def run_arm(server: Server, arm: str, steps: int, iterations: int, optimizer: dict, *, rounds: int | None = None) -> dict:
    """One study to ``done`` (``rounds``: stop after that many trained rounds, for the probe)."""
    t_arm = time.monotonic()
    exclude = arm == "B"
    out: dict = {"arm": arm, "rounds": []}
    with httpx.Client(base_url=server.url, timeout=60) as http:
        created = _post(http, "/api/studies", study_body(f"dry run arm {arm}", steps, iterations, optimizer))
        sid = created["id"]
        tokens = {p["name"]: p["token"] for p in created["participants"]}
        out["study_id"] = sid
        t0 = time.monotonic()
        wait_for(http, sid, lambda s: s["next_action"] == "start_iteration", "rendered")
        out["render_round_1_s"] = round(time.monotonic() - t0, 1)
        print(f"arm {arm}: study {sid}, round 1 rendered in {out['render_round_1_s']} s", flush=True)
        excluded_in = None
        for k in range(1, (rounds or iterations) + 1):
            t_round = time.monotonic()
            _post(http, f"/api/studies/{sid}/iterations")
            # The inattentive bot first, then the experimenter looks, then the careful bots
            # (whose last vote starts the training): see PLAN.md, "The two arms".
            n_random = vote(server.url, sid, tokens, [INATTENTIVE], seed=1000 * k + 1)
            rel = by_name(_get(http, f"/api/studies/{sid}/reliability"))
            newly = []
            if exclude:
                for name, p in rel.items():
                    if p["attention"]["flagged"] and not p["excluded"]:
                        _post(http, f"/api/studies/{sid}/exclusions",
                              {"participant": name, "excluded": True, "reason": "failed attention checks"})
                        newly.append(name)
                        excluded_in = excluded_in or k
            n_careful = vote(server.url, sid, tokens, CAREFUL, seed=1000 * k)
            t_votes = time.monotonic()
            last = k == iterations
            st = wait_for(http, sid, lambda s: s["next_action"] == ("start_validation" if last else "start_iteration"),
                          "trained")
            fitted = _get(http, f"/api/studies/{sid}/summary")["preferences_fitted"]
            a = rel[INATTENTIVE]["attention"]
            row = {"round": k, "votes_random": n_random, "votes_careful": n_careful,
                   "p4_checks_after_its_votes": {"passed": a["passed"], "of": a["of"], "flagged": a["flagged"]},
                   "excluded_now": newly, "preferences_fitted": fitted,
                   "votes_s": round(t_votes - t_round, 1), "train_and_render_s": round(time.monotonic() - t_votes, 1)}
            out["rounds"].append(row)
            print(f"arm {arm} round {k}/{iterations}: {n_random}+{n_careful} votes, p4 checks {a['passed']}/{a['of']}"
                  f"{' FLAGGED' if a['flagged'] else ''}{', excluded now' if newly else ''}; D_preference {fitted}; "
                  f"training+next render {row['train_and_render_s']} s ({st['state']})", flush=True)
        if rounds is not None:
            out["run_s"] = round(time.monotonic() - t_arm, 1)
            return out
        t0 = time.monotonic()
        _post(http, f"/api/studies/{sid}/validation")
        wait_for(http, sid, lambda s: s["state"] == "validating" and s["next_action"] == "wait_for_votes",
                 "validation rendered")
        out["render_validation_s"] = round(time.monotonic() - t0, 1)
        vote(server.url, sid, tokens, [INATTENTIVE], seed=99_001)
        vote(server.url, sid, tokens, CAREFUL, seed=99_000)
        st = _get(http, f"/api/studies/{sid}")
        assert st["state"] == "done", st
        rel = _get(http, f"/api/studies/{sid}/reliability")
        summary = _get(http, f"/api/studies/{sid}/summary")
        r = http.get(f"/api/studies/{sid}/export", params={"format": "json"}, headers=H)
        r.raise_for_status()
        export = r.json()
    v = summary["validation"]
    careful = validation_of(export, CAREFUL)
    if "included" in v:  # the server's figure and the export's count must agree
        assert (v["included"]["k"], v["included"]["n"]) == (careful["k"], careful["n"]), (v, careful)
    out.update({
        "participants": [{"name": p["name"], "kind": KINDS[NAMES.index(p["name"])], "votes": p["votes"],
                          "attention": p["attention"], "self_consistency": p["self_consistency"],
                          "model_agreement": p["model_agreement"], "median_judge_s": p["median_judge_s"],
                          "excluded": p["excluded"],
                          "validation": validation_of(export, [p["name"]])} for p in rel["participants"]],
        "agreement": rel["agreement"], "validation": v, "validation_careful": careful,
        "w_best": summary["w_best"], "preferences_fitted": summary["preferences_fitted"],
        "model_agreement": summary["model_agreement"], "exclusions": export["exclusions"],
        "excluded_in_round": excluded_in, "run_s": round(time.monotonic() - t_arm, 1),
    })
    return out


def decide(arms: dict) -> dict:
    flags = {a: {p["name"]: p["attention"]["flagged"] for p in arms[a]["participants"]} for a in arms}
    random_flagged = all(f[INATTENTIVE] for f in flags.values())
    no_careful_flagged = not any(f[n] for f in flags.values() for n in CAREFUL)
    rate = {a: arms[a]["validation_careful"]["rate"] for a in arms}
    b_not_worse = rate["A"] is not None and rate["B"] is not None and rate["B"] >= rate["A"]
    return {"random_bot_flagged_in_both_arms": random_flagged, "no_careful_bot_flagged": no_careful_flagged,
            "careful_validation_rate": rate, "B_at_least_A": b_not_worse,
            "passed": bool(random_flagged and no_careful_flagged and b_not_worse)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--iterations", type=int, default=5)
    ap.add_argument("--n-update", type=int, default=None, help="N_update (default: the paper's, the study default)")
    ap.add_argument("--probe", action="store_true", help="one round of one study, and the projected run time")
    ap.add_argument("--out", type=Path, default=HERE / "results.json")
    args = ap.parse_args(argv)
    optimizer = {} if args.n_update is None else {"n_update": args.n_update}
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="prefnav-dry-run-") as tmp:
        server = Server(Path(tmp))
        try:
            print(f"server {server.url} on {tmp} (scripted controller, no viewer); load average "
                  f"{os.getloadavg()[0]:.1f}", flush=True)
            if args.probe:
                probe = run_arm(server, "A", args.steps, args.iterations, optimizer, rounds=1)
                r1 = probe["rounds"][0]
                per_round = r1["votes_s"] + r1["train_and_render_s"]
                # two arms: round 1's render, the rounds, the validation (about a round's render)
                projected = 2 * (probe["render_round_1_s"] * 2 + per_round * args.iterations)
                print(json.dumps({"probe": probe, "projected_run_s": round(projected)}), flush=True)
                return 0
            arms = {}
            for arm in ("A", "B"):
                arms[arm] = run_arm(server, arm, args.steps, args.iterations, optimizer)
        finally:
            server.stop()
    result = {"command": "nice -n 19 .venv/bin/python -m experiments.dry_run.crowd " + " ".join(argv or sys.argv[1:]),
              "settings": study_body("(per arm)", args.steps, args.iterations, optimizer),
              "kinds": dict(zip(NAMES, KINDS)), "noise": NOISE, "arms": arms, "decision": decide(arms),
              "run_s": round(time.monotonic() - t0, 1), "load_average_at_end": os.getloadavg()[0]}
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    d = result["decision"]
    print(f"{'PASS' if d['passed'] else 'FAIL'}: {json.dumps(d)}; {result['run_s']:.0f} s; written to {args.out}",
          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
