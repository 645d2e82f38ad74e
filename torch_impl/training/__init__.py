"""Training, evaluation and prediction for the production model (`mmtp.torch_impl.training`).

    from mmtp.spec import Config
    from mmtp.scenes import synthetic_samples
    from mmtp.torch_impl.training import TrainSettings, train, load_model, evaluate_model, format_table

    config = Config()
    result = train(config, TrainSettings(epochs=2), synthetic_samples(config, 256, seed=0),
                   val_data=synthetic_samples(config, 64, seed=1), out_dir="runs/demo")
    model = load_model("runs/demo/best.pt")                # a checkpoint, or a canonical .npz
    print(format_table(evaluate_model(model, "cache/val", train_data="cache/train")))

Stable interfaces (used by `mmtp demo` and `mmtp plot`):

- `TrainSettings` (settings): every setting of a run; recipe fields None = the Config's value
  (NAdam, lr 1e-4 halved every 20 epochs, clip 5, batch 64, 100 epochs, alpha 0.5; dropout is
  `Config.dropout`); JSON round trip (`to_json`, `from_json`, `from_file`).
- `train(config, settings, train_data, val_data=None, out_dir=None, progress=True, *, resume=False,
  plot=False) -> TrainResult` (trainer): data = Samples, a Dataset, a cache folder or a list of them.
  Writes settings.json, metrics.jsonl, last.pt, best.pt (by validation minFDE).
- `load_checkpoint(path, config=None) -> Checkpoint`, `load_model(path, config=None, device=, dtype=)`,
  `export_weights(ckpt, out.npz)` (checkpoint): `torch.load(weights_only=True)` only.
- `TrainState` (state): a run's state (model, optimiser, scheduler, sampler position, step, running
  sums, best epoch, settings, config, encoding), which is what a checkpoint holds:
  `to_checkpoint()` / `save(path)` and `restore(load_checkpoint(path))`.
- metrics.jsonl's keys and lines (metrics_log): `read_metrics`, `val_key(MIN_FDE, 6)` -> "val_minFDE_K=6".
- `constant_velocity(batch)`, `PhysicsBaseline(probabilities)(batch)`, `fit_physics_probabilities`
  (baselines): NumPy, batch -> (trajectories (B, K, T_f, 2), probabilities (B, K)).
- `evaluate_model(model, data, config=None, train_data=None, conventions=("argoverse1",))`,
  `evaluate_predictors`, `format_table`, `ModelPredictor` (evaluate).
- `predictions`, `write_jsonl`, `write_submission`, `read_submission`, `to_city` (predict).
- `plot_learning_curves(metrics.jsonl, out.png)` (curves).
- Every data argument also takes a folder written by `mmtp consolidate` (`mmtp.scenes.consolidated`:
  one memory-mapped .npy per array, for fast random access over single-sample scenario splits).

Modules, one concept each: settings, data (datasets, epoch order, per-process batches),
checkpoint (the file), state (the run's state, saved and restored), distributed (torchrun
environment, process group), trainer (the loop: set up, epoch, step, end of epoch), metrics_log
(metrics.jsonl), baselines, evaluate, predict, curves. The commands (`mmtp train | evaluate | predict | export-weights | consolidate |
curves`) are `mmtp.training_cli` (outside this package, so that building the parser imports no torch).
docs/training.md is the guide.
"""

from .baselines import PHYSICS_MODES, PhysicsBaseline, constant_velocity, fit_physics_probabilities
from .checkpoint import Checkpoint, export_weights, load_checkpoint, load_model
from .curves import plot_learning_curves
from .data import TrainingData, as_dataset, epoch_order, step_batches
from .evaluate import ModelPredictor, evaluate_model, evaluate_predictors, fit_physics, format_table
from .metrics_log import read_metrics
from .predict import predictions, read_submission, to_city, write_jsonl, write_submission
from .settings import TrainSettings
from .state import TrainState
from .trainer import TrainResult, train

__all__ = [
    "Checkpoint", "ModelPredictor", "PHYSICS_MODES", "PhysicsBaseline", "TrainResult", "TrainSettings", "TrainState",
    "TrainingData", "as_dataset", "constant_velocity", "epoch_order", "evaluate_model", "evaluate_predictors",
    "export_weights", "fit_physics", "fit_physics_probabilities", "format_table", "load_checkpoint", "load_model",
    "plot_learning_curves", "predictions", "read_metrics", "read_submission", "step_batches", "to_city", "train", "write_jsonl",
    "write_submission",
]
