"""`mmtp vectors export DIR`: write a golden vector set from the NumPy reference (float64).

For each weight group (the main configuration, and a one-mode K = 1 variant), the canonical
weights (`init_weights(config, seed)`) as .npz and .safetensors; for each case
(`vectors.cases`), one .npz with its inputs, the predictions the loss and metrics are
evaluated on, and the reference's outputs:

    input.{agents, agents_mask, lanes, lane_attributes, lanes_mask, future}
    prediction.{trajectories, scores, probabilities}         (float32-exact float64)
    forward.{trajectories, probabilities, scores, agent_attention, map_attention}
    intermediate.{agent_features, waypoint_features, interaction, map_heads, mode_features, decoder_input}
    loss.{loss, score_loss, trajectory_loss, best_mode, soft_targets, final_displacement_errors}
    metrics.argoverse1.* and metrics.argoverse2.*            (`mmtp.reference.evaluate`, both conventions)

and `manifest.json` (see `vectors.format`). Discrete outputs (best modes, misses) are
compared exactly, so the export refuses a case where a near tie (not an exact, planted one)
or a final error near the miss threshold could go either way in float32.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

import mmtp
from mmtp.conformance.tolerances import tolerance
from mmtp.reference import evaluate, forward, loss
from mmtp.reference.layers import softmax
from mmtp.spec import CONVENTIONS, INPUT_KEYS, INTERMEDIATE_KEYS, OUTPUT_KEYS, Config, init_weights, save_weights
from mmtp.spec.files import atomic_folder, atomic_write, sha256_of
from mmtp.spec.schema import BEST_MODE, SAMPLE_MISS

from .cases import Case, build_cases, float32_exact, real_cases
from .format import FORMAT, array_listing, write_manifest, write_safetensors

DTYPES = ("float32", "float64")
DISCRETE = (BEST_MODE, SAMPLE_MISS)
# where an intermediate is compared: on present slots only (padded slots' features are free)
PRESENT_ONLY = {"intermediate.agent_features": "input.agents_mask", "intermediate.waypoint_features": "input.lanes_mask"}
_NEAR_TIE = 1e-4  # metres: FDE gaps and distances to the threshold closer than this are refused unless exactly 0
# (float32 rounds an FDE of ~30 m computed from float32-exact predictions by ~1e-6 m)


def groups(config: Config) -> dict[str, Config]:
    """The weight groups of a set: the configuration, and the same with one mode (K = 1)."""
    return {"main": config, "k1": config.replace(num_modes=1)}


def _tolerance_entry(name: str) -> dict:
    """The tolerance of one output in both dtypes, with the reasons, from the suite's table."""
    section, _, quantity = name.partition(".")
    leaf = name.rsplit(".", 1)[-1]
    entry: dict = {}
    for dtype in DTYPES:
        if leaf in DISCRETE:
            entry[dtype] = {"atol": 0.0, "rtol": 0.0, "reason": "a discrete choice: equal exactly (every input is "
                            "float32-exact and every near tie is exact or far apart, checked at export)"}
            continue
        kind = "reference" if section in ("forward", "intermediate") else "brute_force"
        t = tolerance(kind, dtype, quantity)
        reason = t.reason if kind == "reference" else (
            f"{t.reason}: the loss and metrics on the case's own float32-exact predictions")
        entry[dtype] = {"atol": t.atol, "rtol": t.rtol, "reason": reason}
    if name in PRESENT_ONLY:
        entry["present_only"] = PRESENT_ONLY[name]
    return entry


def _near_ties(case: Case, arrays: dict[str, np.ndarray], threshold: float) -> list[str]:
    """Where a discrete output of an unplanted case could flip under float32 rounding (planted
    cases are exact by construction: tests/test_vectors.py checks their FDEs)."""
    problems = []
    fde = arrays["loss.final_displacement_errors"]  # [B, M]
    if fde.shape[1] > 1:
        ordered = np.sort(fde, axis=1)
        gap = ordered[:, 1] - ordered[:, 0]
        if np.any((gap > 0) & (gap < _NEAR_TIE)):
            problems.append(f"an FDE gap of {gap.min():.2e} m")
    near = np.abs(arrays["metrics.argoverse1.min_fde"] - threshold)
    if np.any((near > 0) & (near < _NEAR_TIE)):
        problems.append(f"a minFDE {near.min():.2e} m from the miss threshold")
    ordered = np.sort(arrays["prediction.probabilities"], axis=1)
    gaps = np.diff(ordered, axis=1)  # [B, M - 1]
    if np.any((gaps > 0) & (gaps < 1e-6)):
        problems.append("probabilities closer than 1e-6")
    return problems


def case_arrays(case: Case, weights: dict[str, np.ndarray], config: Config) -> dict[str, np.ndarray]:
    """Every array of one case, computed by the reference in float64."""
    batch = case.batch
    arrays = {f"input.{k}": np.asarray(batch[k]) for k in INPUT_KEYS + ("future",)}
    out = forward(weights, {k: batch[k] for k in INPUT_KEYS}, config)
    if case.predictions is None:
        trajectories, scores = out["trajectories"], out["scores"]
    else:
        trajectories, scores = case.predictions["trajectories"], case.predictions["scores"]
    trajectories, scores = float32_exact(trajectories), float32_exact(scores)
    probabilities = float32_exact(softmax(scores, axis=-1))
    arrays.update({"prediction.trajectories": trajectories, "prediction.scores": scores,
                   "prediction.probabilities": probabilities})
    arrays.update({f"forward.{k}": out[k] for k in OUTPUT_KEYS})
    arrays.update({f"intermediate.{k}": out[k] for k in INTERMEDIATE_KEYS})
    p = case.parameters
    parts = loss(trajectories, scores, batch["future"], alpha=p["alpha"], beta=p["beta"])
    arrays.update({f"loss.{k}": np.asarray(v) for k, v in parts.items()})
    for convention in CONVENTIONS:
        metrics = evaluate(trajectories, batch["future"], probabilities, k=p["k"],
                           miss_threshold=p["miss_threshold"], convention=convention)
        arrays.update({f"metrics.{convention}.{k}": np.asarray(v) for k, v in metrics.items()})
    for name, a in arrays.items():
        if a.dtype.kind == "i":
            arrays[name] = a.astype(np.int64)
    return arrays


def export_vectors(root: str | os.PathLike, config: Config, seed: int = 0, argoverse2_dir=None,
                   real_limit: int = 1, overwrite: bool = False) -> dict:
    """Write a vector set to `root`, a new folder (an existing one only with `overwrite`: it is
    replaced whole once the new set is complete, so a failed export leaves it as it was).
    Returns the manifest."""
    target = Path(root)
    if target.exists() and target.is_dir() and not any(target.iterdir()):
        target.rmdir()  # an empty folder is as good as none
    if target.exists() and not overwrite:
        raise ValueError(f"DIR {os.fspath(target)!r}: not empty (pass --overwrite to replace the set)")
    with atomic_folder(target, replace=overwrite, what="vector set") as root:
        return _export(root, config, seed, argoverse2_dir, real_limit)


def _export(root: Path, config: Config, seed: int, argoverse2_dir, real_limit: int) -> dict:
    """`export_vectors` into the folder being built."""
    (root / "weights").mkdir(parents=True, exist_ok=True)
    (root / "cases").mkdir(exist_ok=True)
    configs = groups(config)
    cases = build_cases(configs["main"], configs["k1"], seed)
    if argoverse2_dir:
        cases += real_cases(configs["main"], argoverse2_dir, real_limit)
    files: dict[str, str] = {}
    weight_entries = {}
    weights_of = {}
    for name, cfg in configs.items():
        weights = init_weights(cfg, seed)
        weights_of[name] = weights
        npz, st = f"weights/{name}.npz", f"weights/{name}.safetensors"
        save_weights(root / npz, weights, cfg)
        write_safetensors(root / st, weights, {"format": "mmtp-weights/1", "config": cfg.to_json()})
        files.update({npz: npz, st: st})
        weight_entries[name] = {"config": cfg.to_dict(), "seed": seed, "npz": npz, "safetensors": st,
                                "description": "canonical weights, init_weights(config, seed), float64"}
    case_entries = []
    names = set()
    for case in cases:
        if case.name in names:
            raise ValueError(f"case names must be unique: {case.name!r} twice")
        names.add(case.name)
        cfg = configs[case.group]
        arrays = case_arrays(case, weights_of[case.group], cfg)
        problems = [] if case.predictions is not None else _near_ties(case, arrays, case.parameters["miss_threshold"])
        if problems:
            raise ValueError(f"case {case.name!r}: a discrete output could flip in float32 ({'; '.join(problems)}); "
                             "choose another seed")
        relative = f"cases/{case.name}.npz"
        with atomic_write(root / relative, clean=False, what="vector case") as f:
            np.savez_compressed(f, **arrays)
        files[relative] = relative
        entry = {"name": case.name, "description": case.description, "weights": case.group, "file": relative,
                 "parameters": case.parameters, "arrays": array_listing(arrays)}
        if case.tolerances:  # none of the built-in cases needs one (each meets the defaults)
            entry["tolerances"] = case.tolerances
        case_entries.append(entry)
    output_names = sorted({n for c in case_entries for n in c["arrays"]
                           if not n.startswith(("input.", "prediction."))})
    manifest = {
        "format": FORMAT,
        "description": "golden vectors of the multi-modal Transformer motion predictor (Huang, Mo, Lv, ICRA 2022): "
                       "inputs and the NumPy reference's float64 outputs (docs/vectors.md)",
        "created_by": f"mmtp {getattr(mmtp, '__version__', 'unknown')} `mmtp vectors export`, numpy {np.__version__}",
        "comparison": "an output passes where |actual - expected| <= atol + rtol * |expected| element by element; "
                      "the tolerance column is the implementation's dtype; a case's own \"tolerances\" override",
        "files": {rel: {"sha256": sha256_of(root / rel), "bytes": (root / rel).stat().st_size} for rel in files},
        "weights": weight_entries,
        "cases": case_entries,
        "tolerances": {name: _tolerance_entry(name) for name in output_names},
    }
    write_manifest(root, manifest)
    return manifest


__all__ = ["DISCRETE", "PRESENT_ONLY", "case_arrays", "export_vectors", "groups"]
