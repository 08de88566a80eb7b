"""scripts/alone_in_box.py: the diagnostic runs on the shipped policy and refuses bad sides."""
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "alone_in_box.py"
POLICY = ROOT / "policies" / "checkpoints" / "adaptable.pt"


def _run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), "--policy", str(POLICY), *args],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)


def test_one_row_per_side_and_alone_w():
    out = _run("--sides", "8,12", "--steps", "40")
    assert out.returncode == 0, out.stderr
    rows = [json.loads(line) for line in out.stdout.splitlines()]
    assert [r["side_m"] for r in rows] == [8.0] * 4 + [12.0] * 4
    assert {(r["w_stop"], r["social_terms"]) for r in rows} == {(-0.1, "off"), (-0.1, "max"), (-1.0, "off"), (-1.0, "max")}
    # the rows run at Table II's mid motion numbers, so |v| never exceeds w_maxV = 0.75 m/s
    assert all(0.0 <= r["mean_speed"] <= 0.75 + 1e-6 for r in rows)


def test_bad_sides_are_refused_with_the_option_named():
    for bad in ("ten", "2", "8,100"):
        out = _run("--sides", bad)
        assert out.returncode == 2
        assert "--sides" in out.stderr


def test_bad_steps_are_refused_with_the_option_named():
    for bad in ("0", "-5"):
        out = _run("--sides", "8", "--steps", bad)
        assert out.returncode == 2
        assert "--steps" in out.stderr
