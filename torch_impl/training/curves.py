"""Learning curves: `metrics.jsonl` -> a PNG (matplotlib, headless).

Left: the training loss and its two terms per epoch. Right: minFDE at K = 6 and K = 1 on the
validation set (and the training minFDE over all modes), with the best epoch marked.
"""

from __future__ import annotations

import json
from pathlib import Path


def read_metrics(path: str | Path) -> list[dict]:
    """The lines of a metrics.jsonl (ValueError naming the file and line for a bad one)."""
    path = Path(path)
    lines = []
    for number, text in enumerate(path.read_text().splitlines(), 1):
        if not text.strip():
            continue
        try:
            lines.append(json.loads(text))
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}:{number}: not a JSON line ({exc})") from None
    if not lines:
        raise ValueError(f"{path}: no epochs logged yet")
    return lines


def plot_learning_curves(metrics: str | Path, out: str | Path, title: str | None = None) -> Path:
    """Draw the curves of `metrics` (a metrics.jsonl) into `out` (PNG)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = read_metrics(metrics)
    epochs = [d["epoch"] + 1 for d in lines]
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    for key, label in (("loss", "L"), ("score_loss", "L_score"), ("trajectory_loss", "L_traj")):
        left.plot(epochs, [d[key] for d in lines], marker=".", label=label)
    left.set_xlabel("epoch")
    left.set_ylabel("training loss")
    left.legend()
    right.plot(epochs, [d["train_minFDE_all_modes"] for d in lines], marker=".", label="train minFDE (all modes)")
    for key, label in (("val_minFDE_K=6", "val minFDE K=6"), ("val_minFDE_K=1", "val minFDE K=1")):
        if key in lines[0]:
            right.plot(epochs, [d[key] for d in lines], marker=".", label=label)
    best = lines[-1].get("best_epoch", -1)
    if best >= 0:
        right.axvline(best + 1, color="grey", linestyle=":", label=f"best epoch {best + 1}")
    right.set_xlabel("epoch")
    right.set_ylabel("metres")
    right.legend()
    fig.suptitle(title or str(Path(metrics).parent.name))
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


__all__ = ["plot_learning_curves", "read_metrics"]
