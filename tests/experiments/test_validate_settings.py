"""``experiments.validate_settings``: how a cell's candidates are scored, and bad options."""
import pytest

from experiments.validate_settings import main, score


def test_score_ranks_the_top1_among_the_candidates():
    cell = {"final_candidates": {"score": [0.1, 0.9, 0.5, 0.3], "metric": [40.0, 20.0, 30.0, 10.0]}}
    s = score(cell)
    assert s["top1"] == 20.0  # the highest score picks the second candidate
    assert s["top1_rank"] == 3  # 40 and 30 are better
    assert s["top1_percentile_among_candidates"] == pytest.approx(25.0)  # only 10 is worse
    # ranks of the score 1 4 3 2, of the metric 4 2 3 1: sum d^2 = 14, rho = 1 - 6*14/(4*15)
    assert s["spearman"] == pytest.approx(-0.4)


def test_unknown_setting_is_refused(capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["--out", str(tmp_path / "v"), "--settings", "huge"])
    assert exc.value.code == 2 and "--settings" in capsys.readouterr().err
    assert not (tmp_path / "v").exists()
