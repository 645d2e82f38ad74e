"""The suite's strategies draw from every value the contract's domain declares (`mmtp.spec.domains`).

Every strategy draws a declared dimension through `strategies.choice`, which notes the values it
offers hypothesis (`strategies.OFFERED`); building one example of each family of strategies with
their defaults must have offered every declared value of every dimension (narrowing a strategy
by hand, say history gaps drawn from "none" and "leading" only, fails here and names what is no
longer drawn). The few dimensions that follow from others (the shapes a batch falls under, M
against K, the convention of the check that runs) are checked on the CI profile's own counts,
with the rest, in tests/test_conformance_suite.py.
"""

from __future__ import annotations

from hypothesis import HealthCheck, Phase, find, settings

from mmtp.conformance import strategies
from mmtp.conformance.checks.metrics import _metrics_strategy
from mmtp.spec import small_config
from mmtp.spec.domains import DIMENSIONS, value_key

CONFIG = small_config()
DERIVED = ("batch.shape", "metrics.k_relation", "metrics.convention")


def _offered() -> dict[str, set[str]]:
    strategies.OFFERED.clear()
    once = settings(max_examples=1, database=None, deadline=None, phases=[Phase.generate],
                    suppress_health_check=list(HealthCheck))
    everything = dict(ks=range(1, 9), min_modes=1, max_modes=12, scales=strategies.PREDICTION_SCALES,
                      ties=strategies.TIES, logit_scales=strategies.LOGIT_SCALES, alphas=strategies.ALPHAS,
                      betas=strategies.BETAS)
    for strategy in (strategies.batch_specs(CONFIG, vary_shapes=True), _metrics_strategy(**everything),
                     strategies.configs(CONFIG)):
        find(strategy, lambda example: True, settings=once)
    return {name: set(values) for name, values in strategies.OFFERED.items()}


def test_every_strategy_draws_from_every_declared_value():
    offered = _offered()
    narrowed = {name: sorted({value_key(v) for v in d.values} - offered.get(name, set()))
                for name, d in DIMENSIONS.items() if name not in DERIVED}
    assert {name: missing for name, missing in narrowed.items() if missing} == {}


def test_a_strategy_narrowed_by_hand_is_named(monkeypatch):
    """What a hand-narrowed strategy looks like to the test above: the values it no longer offers."""
    original = strategies.choice

    def narrowed(draw, dimension, values=None, canonical=False):
        if dimension == "agents.history_gaps":
            values = ("none", "leading")
        return original(draw, dimension, values, canonical)

    monkeypatch.setattr(strategies, "choice", narrowed)
    offered = _offered()
    declared = {value_key(v) for v in DIMENSIONS["agents.history_gaps"].values}
    assert declared - offered["agents.history_gaps"] == {"'middle'", "'trailing'", "'scattered'", "'all'"}
