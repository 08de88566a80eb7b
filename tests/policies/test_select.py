"""Checkpoint selection: every candidate scored on the validation layouts, the best one copied."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from policies.config import NetConfig
from policies.networks import Actor
from policies import select as select_module
from policies.policy import Policy, file_sha256, load_policy
from policies.select import VALIDATION_LAYOUTS, SelectionError, select, validation_params, validation_score
from prefnav_cli.main import app
from sim import params as P
from sim.version import source_digest

NET = NetConfig(obs_hidden=8, w_hidden=8, action_hidden=8, merge_hidden=8, gru_hidden=8, head_hidden=8)


def _checkpoint(path, seed):
    torch.manual_seed(seed)
    Policy(Actor(NET), NET, {"name": "adaptable", "updates": seed}).save(path)
    return path


def test_select_scores_every_candidate_and_copies_the_best(tmp_path):
    paths = [_checkpoint(tmp_path / f"p{i}.pt", i) for i in (1, 2)]
    res = CliRunner().invoke(app, ["select", *map(str, paths), "--out", str(tmp_path / "best.pt")])
    assert res.exit_code == 0, res.output
    table = json.loads((tmp_path / "best_selection.json").read_text())
    rows = table["candidates"]
    assert [r["checkpoint"] for r in rows] == [str(p) for p in paths]
    eligible = [r for r in rows if r["eligible"]] or rows
    best = max(eligible, key=lambda r: r["score"])
    assert table["chosen"] == best["checkpoint"]
    assert (tmp_path / "best.pt").read_bytes() == open(best["checkpoint"], "rb").read()
    assert not any(name in ("cafe", "structured", "unstructured", "mixed") for name, _ in VALIDATION_LAYOUTS)
    # the same answer from the library, in two processes
    chosen, rows2 = select(paths, jobs=2)
    assert str(chosen) == best["checkpoint"] and [r["score"] for r in rows2] == [r["score"] for r in rows]


def test_select_refuses_a_missing_checkpoint(tmp_path):
    res = CliRunner().invoke(app, ["select", str(tmp_path / "nope.pt"), "--out", str(tmp_path / "best.pt")])
    assert res.exit_code == 2 and "no such file" in res.output
    assert not (tmp_path / "best.pt").exists()


def test_select_reuses_cached_scores_and_scores_only_new_checkpoints(tmp_path):
    cache = tmp_path / "not-yet" / "scores.jsonl"  # its folder is made, not a traceback after scoring
    first = _checkpoint(tmp_path / "p1.pt", 1)
    select([first], cache=cache)
    assert len(cache.read_text().splitlines()) == 1
    # A cached row is taken as is (its score edited here to prove it is not recomputed) ...
    row = json.loads(cache.read_text())
    row.update(score=1e6, collisions_per_agent=0.0)
    cache.write_text(json.dumps(row) + "\n" + '{"sha256": "torn')  # and a line cut short
    second = _checkpoint(tmp_path / "p2.pt", 2)
    chosen, rows = select([first, second], cache=cache)
    assert chosen == first and rows[0]["score"] == 1e6
    # ... and only the new checkpoint was scored and appended.
    lines = [json.loads(x) for x in cache.read_text().splitlines()[2:]]
    assert [x["checkpoint"] for x in lines] == [str(second)]
    assert rows[1]["score"] == lines[0]["score"] < 1e6


def test_a_colliding_checkpoint_is_not_chosen_whatever_its_score(tmp_path):
    cache = tmp_path / "scores.jsonl"
    paths = [_checkpoint(tmp_path / f"p{i}.pt", i) for i in (1, 2)]
    select(paths, cache=cache)
    rows = [json.loads(x) for x in cache.read_text().splitlines()]
    rows[0].update(score=1e6, collisions_per_agent=0.5)  # the top score, but it hits things
    rows[1].update(score=-1e6, collisions_per_agent=0.05)
    cache.write_text("".join(json.dumps(r) + "\n" for r in rows))
    chosen, table = select(paths, cache=cache)
    assert chosen == paths[1] and [r["eligible"] for r in table] == [False, True]
    assert select(paths, cache=cache, max_collisions=1.0)[0] == paths[0]
    # when nothing qualifies, the score decides, and the CLI says so
    res = CliRunner().invoke(app, ["select", *map(str, paths), "--out", str(tmp_path / "best.pt"),
                                   "--scores", str(cache), "--max-collisions", "0.01"])
    assert res.exit_code == 0 and "choosing on score alone" in res.output
    assert json.loads((tmp_path / "best_selection.json").read_text())["chosen"] == str(paths[0])


def _fixed_checkpoint(path, name="mid_mid", seed=3):
    torch.manual_seed(seed)
    Policy(Actor(NET), NET, {"name": f"fixed-{name}", "fixed_params": name}).save(path)
    return path


def test_a_fixed_w_checkpoint_is_scored_at_its_own_w_only(tmp_path, monkeypatch):
    fixed, adaptable = load_policy(_fixed_checkpoint(tmp_path / "f.pt")), load_policy(_checkpoint(tmp_path / "a.pt", 1))
    assert np.array_equal(validation_params(fixed), P.BASELINES["mid_mid"][None])
    assert np.array_equal(validation_params(adaptable), np.stack(list(P.BASELINES.values())))
    seen = []

    def spy(world, controller, W, **kw):
        seen.append(np.array(W))
        return real_rollout(world, controller, W, **kw)

    real_rollout = select_module.rollout
    monkeypatch.setattr(select_module, "rollout", spy)
    validation_score(fixed, steps=5)
    assert len(seen) == len(VALIDATION_LAYOUTS) and all(np.array_equal(W, P.BASELINES["mid_mid"][None]) for W in seen)


def test_select_says_a_fixed_run_was_scored_at_its_w_and_refuses_mixed_runs(tmp_path):
    fixed = _fixed_checkpoint(tmp_path / "fixed.pt")
    res = CliRunner().invoke(app, ["select", str(fixed), "--out", str(tmp_path / "best.pt")])
    assert res.exit_code == 0, res.output
    table = json.loads((tmp_path / "best_selection.json").read_text())
    assert "at its fixed w mid_mid" in table["how"] and table["candidates"][0]["scored_at"] == "mid_mid"
    adaptable = _checkpoint(tmp_path / "adaptable.pt", 1)
    other = _fixed_checkpoint(tmp_path / "other.pt", "max_max")
    for pair in ((fixed, adaptable), (fixed, other)):
        res = CliRunner().invoke(app, ["select", *map(str, pair), "--out", str(tmp_path / "mixed.pt")])
        assert res.exit_code == 2 and "trained for different w" in res.output, res.output
    assert not (tmp_path / "mixed.pt").exists()
    with pytest.raises(SelectionError):
        select([fixed, adaptable])


def test_a_cached_score_at_the_baselines_is_not_taken_for_a_fixed_w_checkpoint(tmp_path):
    fixed = _fixed_checkpoint(tmp_path / "fixed.pt")
    cache = tmp_path / "scores.jsonl"
    # a row as written before fixed-w checkpoints were scored at their own w: no scored_at
    cache.write_text(json.dumps({"sha256": file_sha256(fixed), "score": 1e6, "collisions_per_agent": 0.0,
                                 "simulator": source_digest()}) + "\n")
    _, rows = select([fixed], cache=cache)
    assert rows[0]["score"] != 1e6 and rows[0]["scored_at"] == "mid_mid"
    _, again = select([fixed], cache=cache)  # the new row is reused
    assert again[0]["score"] == rows[0]["score"] and len(cache.read_text().splitlines()) == 2


def test_a_cached_score_from_another_simulator_is_scored_again(tmp_path):
    first = _checkpoint(tmp_path / "p1.pt", 1)
    cache = tmp_path / "scores.jsonl"
    select([first], cache=cache)
    row = json.loads(cache.read_text())
    assert row["simulator"] == source_digest()
    row["score"] = 1e6
    cache.write_text(json.dumps(row) + "\n")
    assert select([first], cache=cache)[1][0]["score"] == 1e6  # same simulator: reused
    other = {**row, "simulator": "0" * 16, "score": -1e6}
    cache.write_text(json.dumps(row) + "\n" + json.dumps(other) + "\n")  # a later row of another sim/
    assert select([first], cache=cache)[1][0]["score"] == 1e6  # does not hide this simulator's row
    for stale in (other, {k: v for k, v in row.items() if k != "simulator"}):  # another sim/, or none recorded
        cache.write_text(json.dumps(stale) + "\n")
        _, rows = select([first], cache=cache)
        assert abs(rows[0]["score"]) != 1e6 and rows[0]["simulator"] == source_digest()


def test_validation_worlds_are_built_once_and_score_as_freshly_built_ones(tmp_path, monkeypatch):
    name, seed = VALIDATION_LAYOUTS[0]
    assert select_module.validation_world(name, seed) is select_module.validation_world(name, seed)
    policy = load_policy(_checkpoint(tmp_path / "p.pt", 3))
    validation_score(policy, steps=40)  # the shared worlds have run rollouts before
    shared = validation_score(policy, steps=40)
    from sim.bank import World
    from sim.layout import make_layout

    monkeypatch.setattr(select_module, "validation_world", lambda n, s: World.build(make_layout(n, s)))
    assert validation_score(policy, steps=40) == shared


def test_select_refuses_a_scores_file_that_is_no_score_cache(tmp_path):
    """Before, any file was taken and score rows were appended to it (a checkpoint, say)."""
    ckpt = _checkpoint(tmp_path / "p1.pt", 1)
    before = ckpt.read_bytes()
    notes = tmp_path / "notes.txt"
    notes.write_text("not json\n")
    for wrong in (ckpt, notes):
        res = CliRunner().invoke(app, ["select", str(ckpt), "--out", str(tmp_path / "best.pt"), "--scores", str(wrong)],
                                 env={"COLUMNS": "300"})
        assert res.exit_code == 2 and "--scores" in res.output and "is not a score cache" in res.output, res.output
    assert ckpt.read_bytes() == before and notes.read_text() == "not json\n"
    assert not (tmp_path / "best.pt").exists()
