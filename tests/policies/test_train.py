"""A tiny training run end to end: metrics, checkpoints, resume, and the fixed-w variant."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from policies.config import NetConfig, TrainConfig
from policies.policy import load_policy
from policies.collector import crowd_sizes
from policies.train import train

TINY = dict(parallel_collection=False, n_envs=2, n_agents=3, episode_steps=12, n_mazes=1, n_rooms=1, warmup_steps=8, burn_in=2, train_len=4,
            batch_sequences=4, replay_steps=200, updates_per_step=1.0, checkpoint_minutes=100.0,
            net=NetConfig(obs_hidden=8, w_hidden=8, action_hidden=8, merge_hidden=8, gru_hidden=8, head_hidden=8))


def test_tiny_training_run_writes_metrics_checkpoints_and_resumes(tmp_path):
    out = tmp_path / "run"
    path = train(TrainConfig(**TINY), out, minutes=0.12, progress=False)
    pol = load_policy(path)
    assert pol.meta["updates"] > 0 and pol.meta["name"] == "adaptable"
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert len(rows) >= 2 and all(r["episode_return"] for r in rows)
    assert (out / "learning_curve.png").stat().st_size > 1000
    snaps = sorted((out / "snapshots").glob("policy_??????.pt"))
    assert snaps and load_policy(snaps[-1]).meta["updates"] == pol.meta["updates"]
    avg = load_policy(snaps[-1].with_name(snaps[-1].stem + "_avg.pt"))
    assert avg.meta["averaged"] == TrainConfig().actor_average
    # the average lags the acting policy: same shapes, different weights after training
    raw_w = dict(load_policy(snaps[-1]).actor.named_parameters())
    assert any(not torch.equal(p, raw_w[n]) for n, p in avg.actor.named_parameters())
    first = torch.load(out / "train_state.pt", weights_only=False)["counters"]

    train(TrainConfig(**TINY), out, minutes=0.08, resume=True, progress=False)
    second = torch.load(out / "train_state.pt", weights_only=False)["counters"]
    assert second["updates"] > first["updates"] and second["env_steps"] > first["env_steps"]
    assert second["wall_s"] > first["wall_s"]
    assert len(list(csv.DictReader((out / "metrics.csv").open()))) > len(rows)  # appended, not replaced


def test_fixed_parameter_training_uses_the_same_code(tmp_path):
    path = train(TrainConfig(fixed_params="mid_mid", **TINY), tmp_path / "fixed", minutes=0.05, progress=False)
    assert load_policy(path).meta["name"] == "fixed-mid_mid"


def test_the_layout_pool_is_built_at_the_configured_growth(tmp_path, monkeypatch):
    from policies.train import training_world

    cfg = dict(n_mazes=1, n_rooms=1, seed=0)
    cache = tmp_path / "pool.pkl"
    small = training_world(TrainConfig(**cfg), cache=cache, progress=False)
    big = training_world(TrainConfig(layout_growth=1.6, **cfg), cache=cache, progress=False)  # growth is in the cache key
    assert [c.layout.name for c in big.layouts] == ["maze", "room"]
    assert big.scan.shape[0] > small.scan.shape[0]  # more grid cells: larger layouts

    def no_compiling(*args, **kwargs):
        raise AssertionError("the cached pool should have been read, not compiled again")

    monkeypatch.setattr("policies.train.ProcessPoolExecutor", no_compiling)
    again = training_world(TrainConfig(layout_growth=1.6, **cfg), cache=cache, progress=False)
    assert np.array_equal(again.scan, big.scan)


def test_cli_refuses_a_bad_or_changed_layout_growth_before_training(tmp_path):
    import json

    from typer.testing import CliRunner

    from prefnav_cli.main import app

    out = tmp_path / "run"
    out.mkdir()
    (out / "train_state.pt").write_bytes(b"")  # never read: each call is refused first
    (out / "config.json").write_text(json.dumps(TrainConfig(layout_growth=1.2).to_dict()))
    for args, message in ((["--resume", "--layout-growth", "1.5"], "keeps the layouts it started with (growth 1.2)"),
                          (["--layout-growth", "0.5"], "from 1 to 2"),
                          (["--layout-growth", "nan"], "from 1 to 2"),
                          (["--layout-growth", "2.5"], "from 1 to 2")):
        res = CliRunner().invoke(app, ["train", "--out", str(out), *args], env={"COLUMNS": "250"})
        assert res.exit_code == 2 and "--layout-growth" in res.output and message in res.output, (args, res.output)
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "train_state.pt"]


def test_the_collector_process_gives_the_same_run_as_collecting_in_turn(tmp_path):
    states, metrics = {}, {}
    for parallel in (False, True):
        out = tmp_path / f"parallel_{parallel}"
        cfg = TrainConfig(**{**TINY, "parallel_collection": parallel, "collect_steps": 5})
        train(cfg, out, minutes=10.0, rounds=12, progress=False)
        states[parallel] = torch.load(out / "train_state.pt", weights_only=False)
        metrics[parallel] = [{k: v for k, v in r.items() if k not in ("wall_s", "updates_per_s", "env_steps_per_s")}
                             for r in csv.DictReader((out / "metrics.csv").open())]
    inline, process = states[False], states[True]
    assert inline["counters"]["env_steps"] == process["counters"]["env_steps"] == 60  # 12 rounds of 5 steps
    # one update per step after the 8 warm-up steps (steps 9-60), the last round's spent at the end
    assert inline["counters"]["updates"] == process["counters"]["updates"] == 60 - 8
    assert inline["counters"]["episodes"] == process["counters"]["episodes"] == (TINY["n_envs"] + len(crowd_sizes(cfg))) * (60 // 12)  # main envs and small crowds
    for net in ("actor", "q1", "q2", "actor_avg"):
        for name, value in inline["sac"][net].items():
            assert torch.equal(value, process["sac"][net][name]), (net, name)
    assert metrics[False] == metrics[True] and len(metrics[False]) == 60 // 12


def test_a_failing_collector_process_reports_its_error(tmp_path):
    import pytest

    from policies.collector import CollectorError, ProcessCollector

    cfg = TrainConfig(**{**TINY, "fixed_params": "no_such_baseline"})
    with pytest.raises(CollectorError, match="no_such_baseline"):
        ProcessCollector(cfg, tmp_path / "pool.pkl", run_seed=1, warmup_steps=0, progress=False)
    (tmp_path / "empty.pkl").write_bytes(b"")  # a cut-off pool cache: pickle raises EOFError, which is no hang-up
    with pytest.raises(CollectorError, match="EOFError"):
        ProcessCollector(TrainConfig(**TINY), tmp_path / "empty.pkl", run_seed=1, warmup_steps=0, progress=False)


def test_closing_with_a_round_in_flight_ends_the_collector_at_once(tmp_path):
    from policies.collector import ProcessCollector
    from policies.networks import Actor
    from policies.train import actor_weights

    cfg = TrainConfig(**TINY)
    collector = ProcessCollector(cfg, tmp_path / "pool.pkl", run_seed=1, warmup_steps=0, progress=False)
    collector.start(actor_weights(Actor(cfg.net)), 3000)  # a round far larger than the pipe holds
    collector.close()
    assert collector.proc.exitcode == 0  # it stopped by itself, not by terminate() after the timeout


def test_config_overrides_are_typed_and_checked():
    cfg = TrainConfig().with_overrides(["target_entropy=0", "min_alpha=0.03", "batch_sequences=16",
                                        "parallel_collection=false", "net.gru_hidden=32"])
    assert (cfg.target_entropy, cfg.min_alpha, cfg.batch_sequences, cfg.parallel_collection, cfg.net.gru_hidden) \
        == (0.0, 0.03, 16, False, 32)
    assert isinstance(cfg.target_entropy, float) and isinstance(cfg.batch_sequences, int)
    assert TrainConfig().target_entropy == -2.0  # the default itself is untouched
    edge = TrainConfig().with_overrides(["burn_in=0", "warmup_steps=0", "actor_average=0", "target_entropy=-5"])
    assert (edge.burn_in, edge.warmup_steps, edge.actor_average, edge.target_entropy) == (0, 0, 0.0, -5.0)
    for item, message in (("bogus=1", "unknown config key 'bogus'"), ("net=1", "unknown config key 'net'"),
                          ("fixed_params=mid_mid", "unknown config key"), ("net.bogus=3", "unknown config key"),
                          ("layout_growth=5", "layout_growth is set with --layout-growth, not --set"),
                          ("seed=1", "seed is set with --seed"), ("n_envs=4", "n_envs is set with --envs"),
                          ("batch_sequences=1.5", "not a valid int"), ("min_alpha=nan", "not a valid float"),
                          ("parallel_collection=yes", "not a valid bool"), ("min_alpha", "is not KEY=VALUE"),
                          # before, these trained: ZeroDivisionError, torch's "hidden_size must be
                          # greater than zero", or NaN losses reported as a finished run
                          ("replay_steps=0", r"replay_steps: '0' is out of range \(must be >= 1\)"),
                          ("net.gru_hidden=-4", r"net.gru_hidden: '-4' is out of range \(must be >= 1\)"),
                          ("batch_sequences=0", "out of range"), ("lr_actor=0", r"must be > 0\)"),
                          ("gamma=1.5", r"must be > 0 and <= 1\)"), ("actor_average=1", "out of range")):
        with pytest.raises(ValueError, match=message):
            TrainConfig().with_overrides([item])


def test_cli_set_refuses_bad_items_and_resumed_runs_before_training(tmp_path):
    from typer.testing import CliRunner

    from prefnav_cli.main import app

    out = tmp_path / "run"
    out.mkdir()
    (out / "train_state.pt").write_bytes(b"")  # never read: each call is refused first
    for args, message in ((["--set", "bogus=1"], "unknown config key 'bogus'"),
                          (["--set", "min_alpha=x"], "not a valid float"),
                          (["--resume", "--set", "min_alpha=0.03"], "keeps the config it started with")):
        res = CliRunner().invoke(app, ["train", "--out", str(out), *args], env={"COLUMNS": "250"})
        assert res.exit_code == 2 and "--set" in res.output and message in res.output, (args, res.output)
    assert sorted(p.name for p in out.iterdir()) == ["train_state.pt"]
    # options a resumed run keeps from its config: a different one is refused, not ignored
    # (before, --resume --fixed mid_mid went on training the adaptable policy without a word)
    (out / "config.json").write_text(json.dumps(TrainConfig().to_dict()))
    for args, message in ((["--fixed", "mid_mid"], "keeps its own fixed_params (None)"),
                          (["--seed", "3"], "keeps its own seed (0)"), (["--envs", "4"], "keeps its own n_envs (16)")):
        res = CliRunner().invoke(app, ["train", "--out", str(out), "--resume", *args], env={"COLUMNS": "250"})
        assert res.exit_code == 2 and args[0] in res.output and message in res.output, (args, res.output)
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "train_state.pt"]


def test_cli_refuses_a_device_it_cannot_use_before_training(tmp_path):
    import torch
    from typer.testing import CliRunner

    from prefnav_cli.main import app

    def said(res) -> str:  # the message without the error box's borders and line breaks
        return " ".join(res.output.replace("│", " ").split())

    out = tmp_path / "run"
    res = CliRunner().invoke(app, ["train", "--out", str(out), "--minutes", "0.1", "--device", "tpu"])
    assert res.exit_code == 2 and "is not cpu, cuda or cuda:N" in said(res)
    if not torch.cuda.is_available():
        res = CliRunner().invoke(app, ["train", "--out", str(out), "--minutes", "0.1", "--device", "cuda"])
        assert res.exit_code == 2 and "torch sees no CUDA device here" in said(res)
    assert not (out / "config.json").exists()  # refused before anything was written
