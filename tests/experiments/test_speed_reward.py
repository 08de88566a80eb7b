"""experiments.speed_reward: the reference controllers against the simulator's own tests, the
plan's decision rule by hand, a tiny run end to end, and bad options."""
from __future__ import annotations

import json

import numpy as np
import pytest

from experiments.speed_reward import __main__ as SR
from experiments.speed_reward.controllers import Brake, Capped, commanded_outcome, speed_to_action
from experiments.speed_reward.report import decide
from sim import params as P
from sim.env import NavEnv, command_to_velocity
from sim.scripted import ScriptedController


def crowd(seed=0, n_agents=5, part="max"):
    env = NavEnv(SR.world("mixed"), n_envs=2, n_agents=n_agents, max_steps=100, seed=seed)
    w = np.repeat(np.repeat(P.BASELINES[f"{part}_mid"][None, None], n_agents, 1), 2, 0)
    return env, w, env.reset(w)


def test_speed_and_action_are_inverse():
    w = P.BASELINES["mid_mid"]
    v = np.array([-0.2, 0.0, 0.3, 0.75])
    a = np.stack([speed_to_action(v, w), np.zeros_like(v)], axis=-1)
    np.testing.assert_allclose(command_to_velocity(a, w)[0], v, atol=1e-12)
    assert speed_to_action(np.array(0.75), w) == pytest.approx(1.0)  # w_maxV is the top of the range


def test_capped_never_exceeds_its_cap_and_is_scripted_below_it():
    env, w, obs = crowd()
    caps = np.array([0.1, 10.0])  # one cap per environment row; the second never binds
    a_cap, _ = Capped(caps).act(obs, w)
    a_ref, _ = ScriptedController().act(obs, w)
    assert (command_to_velocity(a_cap[0], w[0])[0] <= 0.1 + 1e-9).all()
    np.testing.assert_allclose(a_cap[1], a_ref[1])
    np.testing.assert_allclose(a_cap[..., 1], a_ref[..., 1])  # steering untouched


def test_commanded_outcome_is_what_the_step_then_computes():
    env, w, obs = crowd(seed=3)
    rng = np.random.default_rng(0)
    stops = 0
    for _ in range(25):
        action = rng.uniform(-1, 1, (2, 5, 2))
        t_social, stop = commanded_outcome(env, action)
        out = env.step(action)
        np.testing.assert_array_equal(t_social, out.t_social)
        np.testing.assert_array_equal(stop, out.stop)
        stops += int(out.stop.sum())
    assert stops > 0  # the comparison covered stops, not only free motion


def test_brake_keeps_the_limits_whenever_a_candidate_can():
    env, w, obs = crowd(seed=5, n_agents=8)
    kept = 0
    for _ in range(30):
        action = Brake().act_env(env, obs, w)
        t, s = commanded_outcome(env, action)
        # It could have kept both with a full stop or a slow reverse of the scripted heading
        # at least as well as with what it chose: check the rule on the chosen command.
        free = ~s & (t >= w[..., P.SOCIAL_LIMIT])
        scripted, _ = ScriptedController().act(obs, w)
        t0, s0 = commanded_outcome(env, scripted)
        assert (free | ~(~s0 & (t0 >= w[..., P.SOCIAL_LIMIT]))).all()  # never worse than the scripted command
        kept += int(free.sum())
        obs = env.step(action).obs
    assert kept > 0


def fig(policy, brake, brake_rho, cap):
    return {"policy": {"return": policy, "rho": 0.0}, "brake": {"return": brake, "rho": brake_rho},
            "best cap": {"return": cap, "rho": 0.0}}


def test_decision_rule_by_hand():
    assert decide(fig(-9, 5, 0.9, -8)).startswith("1b")  # only the seeing reference beats the freeze
    assert decide(fig(-9, 5, 0.9, 2)).startswith("1a")  # scan-only control does too
    assert decide(fig(-9, 0, 0.9, 5)).startswith("2")  # 9 above is not 10 above
    assert decide(fig(-9, 20, 0.5, 5)).startswith("2")  # better, but speed does not follow w_maxV


def test_tiny_run_writes_results_and_report(tmp_path):
    SR.run(tmp_path, None, seeds=(1,), steps=3, envs={"mixed": 2}, parts=("max",))
    doc = json.loads((tmp_path / "results.json").read_text())
    n_caps = sum(1 + sum(c < mv for c in SR.CAPS) for mv in SR.MAX_V)
    assert len(doc["rows"]) == 2 * len(SR.MAX_V) + n_caps
    assert all(r["return"] == pytest.approx(r["base"] + r["progress"] + r["stop"] + r["social"]) for r in doc["rows"])
    assert all(r["base"] == pytest.approx(-0.01 * 3) for r in doc["rows"])  # SPEC §4: -0.01 per step
    text = SR.write_report(doc, tmp_path)
    assert "**mixed**" in text
    assert (tmp_path / "table.md").read_text().count("| mixed | max |") == 3
    assert (tmp_path / "figure.png").stat().st_size > 0


def test_bad_options_are_named(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        SR.main(["run", "--steps", "0", "--out", str(tmp_path)])
    assert e.value.code == 2 and "--steps" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        SR.main(["report", "--out", str(tmp_path)])
    assert e.value.code == 2 and "no results.json" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        SR.main(["run", "--policy", str(tmp_path / "missing.pt"), "--out", str(tmp_path)])
    assert e.value.code == 2 and "--policy" in capsys.readouterr().err
