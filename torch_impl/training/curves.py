"""Learning curves: `metrics.jsonl` -> a PNG (matplotlib, headless).

Left: the training loss and its two terms per epoch. Right: minFDE at K = 6 and K = 1 on the
validation set (and the training minFDE over all modes), with the best epoch marked.
"""

from __future__ import annotations

from pathlib import Path

from mmtp.spec.files import atomic_path
from mmtp.spec.schema import LOSS, MIN_FDE, SCORE_LOSS, TRAJECTORY_LOSS

from .evaluate import KS
from .metrics_log import BEST_EPOCH, EPOCH, TRAIN_MIN_FDE, read_metrics, val_key

LOSS_LABELS = {LOSS: "L", SCORE_LOSS: "L_score", TRAJECTORY_LOSS: "L_traj"}
FORMATS = ("png", "svg", "pdf")  # by the file name's suffix


def plot_learning_curves(metrics: str | Path, out: str | Path, title: str | None = None) -> Path:
    """Draw the curves of `metrics` (a metrics.jsonl) into `out` (PNG, SVG or PDF by its suffix), atomically."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = read_metrics(metrics)
    epochs = [d[EPOCH] + 1 for d in lines]
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    for key, label in LOSS_LABELS.items():
        left.plot(epochs, [d[key] for d in lines], marker=".", label=label)
    left.set_xlabel("epoch")
    left.set_ylabel("training loss")
    left.legend()
    right.plot(epochs, [d[TRAIN_MIN_FDE] for d in lines], marker=".", label=f"train {MIN_FDE} (all modes)")
    for k in KS:
        if val_key(MIN_FDE, k) in lines[0]:
            right.plot(epochs, [d[val_key(MIN_FDE, k)] for d in lines], marker=".", label=f"val {MIN_FDE} K={k}")
    best = lines[-1].get(BEST_EPOCH, -1)
    if best >= 0:
        right.axvline(best + 1, color="grey", linestyle=":", label=f"best epoch {best + 1}")
    right.set_xlabel("epoch")
    right.set_ylabel("metres")
    right.legend()
    fig.suptitle(title or str(Path(metrics).parent.name))
    fig.tight_layout()
    out = Path(out)
    fmt = out.suffix.lower().lstrip(".")
    if fmt not in FORMATS:
        plt.close(fig)
        raise ValueError(f"out {str(out)!r}: expected a file name ending in {', '.join('.' + f for f in FORMATS)}")
    try:
        with atomic_path(out, what="learning curves") as tmp:
            fig.savefig(tmp, dpi=100, format=fmt)
    finally:
        plt.close(fig)
    return out


__all__ = ["FORMATS", "plot_learning_curves", "read_metrics"]
