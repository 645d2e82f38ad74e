"""The cases of a golden vector set: inputs chosen for what the property checks care about.

Each case is a batch (the model's five inputs and a `future`), the predictions the loss and
the metrics are evaluated on, and the loss/metric parameters. A case's predictions are the
reference's own outputs, except where a case plants them (ties, the miss threshold).

Every float input is float32-exact (stored as float64 numbers that float32 holds exactly),
so a float32 port receives the very numbers the float64 reference saw, and a planted tie or
threshold stays exact in either precision. Padded slots hold junk on purpose (NaN, +-inf,
1e30; attributes 99, -7, 2^40): an implementation must ignore them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mmtp.conformance.batches import build_batch
from mmtp.spec import Config

JUNK_FLOATS = (np.nan, np.inf, -np.inf, 1e30)
JUNK_ATTRIBUTES = (99, -7, 2**40)


@dataclass
class Case:
    name: str
    description: str
    batch: dict[str, np.ndarray]  # the five inputs and "future"
    group: str = "main"  # which weights / configuration (see export.GROUPS)
    predictions: dict[str, np.ndarray] | None = None  # planted trajectories/scores; None: the reference's own
    parameters: dict = field(default_factory=lambda: {"alpha": 0.5, "beta": 1.0, "k": 6, "miss_threshold": 2.0})
    tolerances: dict[str, dict] = field(default_factory=dict)  # per-output overrides {output: {dtype: {atol, rtol, reason}}}


def float32_exact(a: np.ndarray) -> np.ndarray:
    """The float64 array of the nearest float32 values (junk such as NaN and inf kept)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return np.asarray(a, dtype=np.float64).astype(np.float32).astype(np.float64)


def _clean(batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    out = dict(batch)
    for key in ("agents", "lanes", "future"):
        out[key] = float32_exact(out[key])
    out["lane_attributes"] = np.asarray(out["lane_attributes"], dtype=np.int64)
    return out


def with_junk(batch: dict[str, np.ndarray], seed: int) -> dict[str, np.ndarray]:
    """Junk in every padded agent and lane slot (floats from JUNK_FLOATS, attributes from JUNK_ATTRIBUTES)."""
    rng = np.random.default_rng(seed)
    out = {k: np.array(v) for k, v in batch.items()}
    for key, mask in (("agents", "agents_mask"), ("lanes", "lanes_mask")):
        padded = ~out[mask]
        junk = rng.choice(np.array(JUNK_FLOATS), size=out[key].shape)
        out[key][padded] = junk[padded]
    padded = ~out["lanes_mask"]
    junk = rng.choice(np.array(JUNK_ATTRIBUTES, dtype=np.int64), size=out["lane_attributes"].shape)
    out["lane_attributes"][padded] = junk[padded]
    return out


def _batch(config: Config, **kwargs) -> dict[str, np.ndarray]:
    return _clean(build_batch(config, **kwargs))


def _grid(a) -> np.ndarray:
    """`a` rounded to multiples of 2^-8: float32-exact values, so ties stay ties in any precision."""
    return np.round(np.asarray(a) * 256.0) / 256.0


def _tie_predictions(config: Config, future: np.ndarray, seed: int) -> dict[str, np.ndarray]:
    """Sample 0: modes 0 and 1 share the final point with different paths (an FDE tie: the
    first, mode 0, is best), and every score is equal (a probability tie: the stable order
    keeps the submitted one). Sample 1: modes 1 and 2 tie at the smallest FDE, and modes 0
    and 1 tie in probability. All values are multiples of 2^-8 (float32-exact)."""
    rng = np.random.default_rng(seed)
    b, t = future.shape[0], config.future_steps
    m = config.num_modes
    y = _grid(future[:, None] + rng.normal(0.0, 1.5, (b, m, t, 2)))  # [B, M, T, 2]
    scores = _grid(rng.normal(0.0, 1.0, (b, m)))
    offset = np.array([0.75, -0.5])  # the tied modes' common final error
    y[0, 0, -1] = y[0, 1, -1] = _grid(future[0, -1] + offset)
    y[0, 1, :-1] += 0.5  # same end, another path
    y[0, 2:, -1] = _grid(future[0, -1] + 3.0)  # the other modes further away
    scores[0] = 0.25
    if b > 1 and m >= 3:
        y[1, 1, -1] = y[1, 2, -1] = _grid(future[1, -1] + offset)
        y[1, 2, :-1] -= 0.25
        y[1, 0, -1] = _grid(future[1, -1] + 2.5)
        y[1, 3:, -1] = _grid(future[1, -1] - 4.0)
        scores[1, 0] = scores[1, 1] = 1.0
    return {"trajectories": y, "scores": scores}


def _threshold_predictions(config: Config, future: np.ndarray, seed: int) -> dict[str, np.ndarray]:
    """The best final displacement is exactly 2.0 m (a hit), 2 + 2^-18 (a miss) and 2 - 2^-18 (a
    hit) in samples 0, 1, 2: the error is along x, exact in float32 when the future's final x is
    a multiple of 2^-8 below 16 m... so the future's final point is put on that grid first."""
    rng = np.random.default_rng(seed)
    b, t, m = future.shape[0], config.future_steps, config.num_modes
    y = future[:, None] + np.round(rng.normal(0.0, 1.0, (b, m, t, 2)) * 256) / 256  # [B, M, T, 2]
    gaps = [2.0, 2.0 + 2.0**-18, 2.0 - 2.0**-18]
    for i in range(b):
        y[i, :, -1] = future[i, -1] + np.array([5.0, 5.0])  # every mode far ...
        y[i, 0, -1] = future[i, -1] + np.array([gaps[i % 3], 0.0])  # ... but mode 0 at the gap
    scores = np.round(rng.normal(0.0, 1.0, (b, m)) * 256) / 256
    return {"trajectories": y, "scores": scores}


def _on_grid(future: np.ndarray) -> np.ndarray:
    """Final points on the 2^-8 grid (so that point + 2 + 2^-18 is float32-exact below 16 m)."""
    out = np.array(future)
    out[:, -1] = np.round(out[:, -1] * 256.0) / 256.0
    return out


def build_cases(config: Config, k1_config: Config, seed: int = 0) -> list[Case]:
    """The synthetic cases (real Argoverse 2 scenes are added by `export` when available)."""
    c = config
    n, l = c.num_agents, c.num_lanes
    cases = [
        Case("typical", "a realistic batch: some neighbours and lanes padded (zeros in padded slots)",
             _batch(c, batch_size=3, num_agents=n, num_lanes=l, seed=seed + 1)),
        Case("no_neighbours", "the target alone: N = 1",
             _batch(c, batch_size=2, num_agents=1, num_lanes=l, seed=seed + 2)),
        Case("no_lanes", "no lane slot at all: L = 0 (the map attention attends to nothing: all zeros)",
             _batch(c, batch_size=2, num_agents=n, num_lanes=0, seed=seed + 3)),
        Case("full_padding_junk", "every neighbour and every lane padded, junk (NaN, inf, 1e30; attributes "
             "99, -7, 2^40) in every padded slot",
             with_junk(_batch(c, batch_size=2, num_agents=n, num_lanes=l, agent_padding=1.0, lane_padding=1.0,
                              seed=seed + 4), seed + 40)),
        Case("padding_junk", "about half the neighbours and lanes padded, junk in the padded slots",
             with_junk(_batch(c, batch_size=3, num_agents=n, num_lanes=l, agent_padding=0.5, lane_padding=0.5,
                              seed=seed + 5), seed + 50)),
        Case("partial_histories", "every agent's history starts late (zeros before its first step), "
             "no padding", _batch(c, batch_size=3, num_agents=n, num_lanes=l, agent_padding=0.0,
                                  lane_padding=0.0, partial_histories=True, seed=seed + 6)),
        Case("other_waypoints", "a W other than the configuration's (W = 1 and the lanes' max-pool of one "
             "waypoint)", _batch(c, batch_size=2, num_agents=n, num_lanes=l, waypoints=1, seed=seed + 7)),
    ]
    unknown = _batch(c, batch_size=2, num_agents=n, num_lanes=l, lane_padding=0.0, seed=seed + 8)
    unknown["lane_attributes"][:, ::2] = -1  # every other lane: all attributes unknown (an all-zero one-hot)
    unknown["lane_attributes"][:, 1::2, 0] = -1  # the rest: turn direction unknown only
    cases.append(Case("unknown_lane_attributes", "present lanes with attributes -1 (unknown: all-zero one-hot "
                      "groups), all of them or the turn direction only", unknown))
    ties = _batch(c, batch_size=2, num_agents=n, num_lanes=l, seed=seed + 9)
    cases.append(Case("ties", "planted predictions: an exact FDE tie (same final point, other paths; the first "
                      "mode is best) and exact probability ties (a stable sort keeps the submitted order)",
                      ties, predictions=_tie_predictions(c, ties["future"], seed + 90)))
    miss = _batch(c, batch_size=3, num_agents=n, num_lanes=l, seed=seed + 10)
    miss["future"] = _on_grid(miss["future"])
    cases.append(Case("miss_threshold", "planted predictions whose best FDE is exactly 2.0 m (a hit), "
                      "2 + 2^-18 (a miss) and 2 - 2^-18 (a hit): a miss is FDE > 2.0 strictly",
                      miss, predictions=_threshold_predictions(c, miss["future"], seed + 100)))
    far = _batch(c, batch_size=2, num_agents=n, num_lanes=l, scale="far", seed=seed + 11)
    cases.append(Case("large_coordinates", "positions and speeds x 100 (kilometres: a frame that was never "
                      "centred); float32 keeps the default tolerances here (measured within 0.3 of them)", far))
    cases.append(Case("single_mode", "K = 1: a configuration with one mode (one multi-modal head; "
                      "probabilities exactly 1)",
                      _batch(k1_config, batch_size=2, num_agents=n, num_lanes=l, seed=seed + 12), group="k1",
                      parameters={"alpha": 0.5, "beta": 1.0, "k": 1, "miss_threshold": 2.0}))
    return cases


def real_cases(config: Config, root, limit: int = 1) -> list[Case]:
    """Up to `limit` real Argoverse 2 scenarios under `root` (MMTP_ARGOVERSE2_DIR), each encoded by
    `mmtp.scenes` at export time (its focal track at the scenario's current step)."""
    from pathlib import Path

    from mmtp.scenes import encode_sample, load_scenario, stack_samples

    folder = Path(root) / "scenarios"
    if not folder.is_dir():
        folder = Path(root)
    cases = []
    for path in sorted(p for p in folder.iterdir() if p.is_dir())[:limit]:
        scene = load_scenario(path)
        batch = _clean(stack_samples([encode_sample(scene, config)]))
        cases.append(Case(f"argoverse2_{path.name[:8]}", f"real Argoverse 2 scenario {path.name} (focal track at "
                          "its current step), encoded by mmtp.scenes at export time", batch))
    return cases


CaseBuilder = Callable[[Config, Config, int], list[Case]]

__all__ = ["Case", "JUNK_ATTRIBUTES", "JUNK_FLOATS", "build_cases", "float32_exact", "real_cases", "with_junk"]
