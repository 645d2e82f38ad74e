"""Figures: the paper's Fig. 3 (predictions on a scene) and Fig. 4 (each mode's attention).

    from mmtp.viz import fig3, fig4, load_predictor, save, scene_sample
    predictor = load_predictor(weights="trained.npz")         # or checkpoint=..., or seed=0 (random)
    sample = scene_sample("synthetic:3", predictor.config, 0)    # or scene_samples(...) for all of them
    outputs = predictor.predict(sample)                        # the model's own outputs
    save(fig3(sample, outputs, predictor.label), "fig3.png")
    save(fig4(sample, outputs, predictor.label), "fig4.svg")

Modules: `inputs` (a SCENE argument -> encoded samples), `model` (weights, checkpoint or random
-> the model's outputs on one sample), `figures` (Fig. 3, Fig. 4, save), `cli` (`mmtp plot`).
Needs matplotlib (the `plot` extra); runs on the Agg backend. Importing the package (as
`mmtp plot`'s registration does) imports neither matplotlib nor torch.
"""

from __future__ import annotations

_LAZY = {"ATTENTION_THRESHOLD": "figures", "fig3": "figures", "fig4": "figures", "save": "figures",
         "scene_samples": "inputs", "scene_sample": "inputs", "Predictor": "model", "load_predictor": "model"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = ["ATTENTION_THRESHOLD", "Predictor", "fig3", "fig4", "load_predictor", "save", "scene_sample",
           "scene_samples"]
