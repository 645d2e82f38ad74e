"""`benchmarks/real_cv.py`'s summary and goals, on results lines whose means are worked out by hand."""

from __future__ import annotations

from mmtp.benchmarks.real_cv import summarise
from mmtp.spec.schema import BRIER_MIN_FDE, MIN_ADE, MIN_FDE, MISS_RATE


def _metrics(min_fde: float, brier: float) -> dict:
    return {MIN_ADE: min_fde / 2, MIN_FDE: min_fde, BRIER_MIN_FDE: brier, MISS_RATE: 0.1}


def _line(holdout: str, seed: int, model6: float, model1: float, brier6: float) -> dict:
    by_k = lambda six, one, b6: {"K=6": _metrics(six, b6), "K=1": _metrics(one, one)}  # noqa: E731
    return {"holdout": holdout, "seed": seed, "cpu_s": 120.0 + seed,
            "metrics": {"samples": 100, "argoverse1": {
                "model": by_k(model6, model1, brier6),
                "constant_velocity": by_k(1.2, 1.2, 1.2),
                "physics": by_k(1.0, 2.0, 1.5)}}}


def test_the_summary_averages_sources_of_seed_means_and_states_each_goal():
    # source "scenario": model minFDE@6 0.8 and 1.0 (mean 0.9, 10% below physics' 1.0);
    # source "log_3b3570b4": 0.4 and 0.6 (mean 0.5, 50% below): 30% on average, the goal (15%) met.
    # minFDE@1: 1.1, 1.3 -> 1.2 and 1.4, 1.6 -> 1.5: mean 1.35 against constant velocity's 1.2, missed.
    results = [_line("scenario", 0, 0.8, 1.1, 1.0), _line("scenario", 1, 1.0, 1.3, 1.2),
               _line("log_3b3570b4", 0, 0.4, 1.4, 1.1), _line("log_3b3570b4", 1, 0.6, 1.6, 1.3)]
    text = summarise(results)
    model6 = next(line for line in text.splitlines() if line.startswith("model") and line.split()[1] == "6")
    assert "0.700 [0.500-0.900] (0.200)" in model6  # minFDE: mean of 0.9 and 0.5, their range, seed range 0.2
    assert "0.350 [0.250-0.450] (0.100)" in model6  # minADE = minFDE / 2 here
    assert "below physics by +30.0% (per source +10.0%, +50.0%)" in text and "goal >= 15%: met" in text
    assert "minFDE@1 vs constant velocity: 1.350 against 1.200 (+12.5%; below on 0 of 2 sources): missed" in text
    # brier@6: (1.0 + 1.2) / 2 = 1.1 and (1.1 + 1.3) / 2 = 1.2 -> 1.15: below constant velocity's 1.2 on one source (1.2 is not below 1.2)
    assert "brier-minFDE@6 vs constant velocity: 1.150 against 1.200 (-4.2%; below on 1 of 2 sources): met" in text
    assert "brier-minFDE@6 vs physics: 1.150 against 1.500" in text
    assert "per fold of 2 seeds up to 4.0 min" in text  # 120 + 121 s
