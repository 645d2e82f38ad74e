"""The paper's Fig. 3 (predictions on a scene) and Fig. 4 (each mode's attention over the map).

Everything is drawn in the sample's target-centred frame (metres; the target at the origin,
heading along +x), from the model's input (`Sample`) and the model's outputs as they are:

    fig3(sample, outputs)   lanes (the L nearest, as W waypoints), the target's history, the
                            neighbours' histories, the K predicted trajectories, each in its
                            mode's colour (thicker = more probable) and labelled with its
                            probability, the ground truth
    fig4(sample, outputs)   one panel per mode, most probable first: the waypoints whose
                            attention `map_attention[m, l, w]` exceeds 0.01 (the paper's
                            threshold), coloured by that attention (darker = more, one colour
                            scale for all panels), the mode's trajectory in its colour, its
                            probability and the share of its attention the drawn waypoints hold;
                            the view holds every drawn waypoint of every mode

A mode has one colour in both figures (`mode_colour`). Titles are wrapped to the figure's
width, so a long scene id (a sensor log's) is never clipped.

`outputs` holds trajectories (M, T_f, 2), probabilities (M,) and map_attention (M, L, W) for
one sample (`mmtp.viz.model.Predictor.predict`). A history row that is all zeros is the
encoder's padding for an unobserved step (docs/scenes.md) and is not drawn, except the
target's current step, which is the origin by construction.

Matplotlib runs on the Agg backend (no display). `save(fig, path)` writes PNG or SVG by suffix.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import textwrap  # noqa: E402

from matplotlib import patheffects  # noqa: E402
from matplotlib.colors import LinearSegmentedColormap, Normalize  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from mmtp.scenes import Sample  # noqa: E402
from mmtp.spec.files import atomic_path  # noqa: E402

ATTENTION_THRESHOLD = 0.01  # the paper's Fig. 4: waypoints with attention above this are drawn
MARGIN_M = 8.0  # metres of context around the drawn trajectories
MIN_SPAN_M = 40.0  # the smallest side of the view, metres
FORMATS = ("png", "svg")

LANE = dict(color="0.78", lw=1.0, zorder=1)
LANE_DOT = dict(color="0.65", s=4, zorder=1, linewidths=0)
TARGET = dict(color="tab:blue", lw=2.2, zorder=4)
NEIGHBOUR = dict(color="tab:orange", lw=1.2, alpha=0.9, zorder=3)
TRUTH = dict(color="tab:red", lw=2.0, ls="--", zorder=5)
# a white outline around the labels at the trajectories' ends: readable over dark lines
LABEL_HALO = (patheffects.withStroke(linewidth=2.5, foreground="white"),)
# one colour per mode, the same in Fig. 3 and Fig. 4: none of the target's blue, the neighbours'
# orange, the ground truth's red, the lanes' grey or the attention's purple (Dark2, then more)
MODE_COLOURS = ("#1b9e77", "#e7298a", "#66a61e", "#e6ab02", "#a6761d", "#4d4d4d", "#17becf", "#8c564b")
# Purples from a visible light tint (attention just above the threshold) to its darkest
ATTENTION_CMAP = LinearSegmentedColormap.from_list("attention", plt.get_cmap("Purples")(np.linspace(0.3, 1.0, 64)))


def _check(sample: Sample, outputs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three drawn outputs, shapes checked against the sample."""
    missing = [k for k in ("trajectories", "probabilities", "map_attention") if k not in outputs]
    if missing:
        raise ValueError(f"outputs: missing {missing}; expected one sample's trajectories, probabilities and "
                         f"map_attention (Predictor.predict)")
    traj = np.asarray(outputs["trajectories"], dtype=float)  # (M, T_f, 2)
    prob = np.asarray(outputs["probabilities"], dtype=float)  # (M,)
    attn = np.asarray(outputs["map_attention"], dtype=float)  # (M, L, W)
    m = prob.shape[0] if prob.ndim == 1 else -1
    if (traj.ndim != 3 or traj.shape[0] != m or traj.shape[2] != 2 or traj.shape[1] != sample.future.shape[0]
            or attn.shape != (m,) + sample.lanes.shape[:2]):
        raise ValueError(f"outputs: expected trajectories (M, {sample.future.shape[0]}, 2), probabilities (M,) "
                         f"and map_attention (M, {sample.lanes.shape[0]}, {sample.lanes.shape[1]}) for one "
                         f"sample, got {traj.shape}, {prob.shape}, {attn.shape}")
    return traj, prob, attn


def observed_history(sample: Sample, slot: int) -> np.ndarray:
    """The observed (x, y) of agent `slot`'s history, oldest first. -> (n, 2), n <= T_h"""
    rows = np.asarray(sample.agents[slot], dtype=float)  # (T_h, 5)
    keep = np.any(rows != 0, axis=1)
    if slot == 0:
        keep[-1] = True  # the target's current position is the frame's origin
    return rows[keep, :2]


def _draw_lanes(ax, sample: Sample) -> None:
    present = np.flatnonzero(sample.lanes_mask)
    for k, l in enumerate(present):
        xy = np.asarray(sample.lanes[l, :, :2], dtype=float)  # (W, 2)
        ax.plot(xy[:, 0], xy[:, 1], label="lanes (model input)" if k == 0 else None, **LANE)
    if present.size:
        xy = np.asarray(sample.lanes[present, :, :2], dtype=float).reshape(-1, 2)  # (L' W, 2)
        ax.scatter(xy[:, 0], xy[:, 1], **LANE_DOT)


def _draw_agents(ax, sample: Sample, neighbours: bool = True) -> None:
    if neighbours:
        first = True
        for slot in np.flatnonzero(sample.agents_mask)[1:]:
            h = observed_history(sample, int(slot))
            if len(h) == 0:
                continue
            ax.plot(h[:, 0], h[:, 1], label="neighbours' histories" if first else None, **NEIGHBOUR)
            ax.plot(h[-1, 0], h[-1, 1], "o", ms=3.5, color=NEIGHBOUR["color"], zorder=3)
            first = False
    h = observed_history(sample, 0)
    ax.plot(h[:, 0], h[:, 1], label="target's history", **TARGET)
    ax.plot(0.0, 0.0, "o", ms=6, color=TARGET["color"], zorder=6)


def _draw_truth(ax, sample: Sample) -> None:
    f = np.asarray(sample.future, dtype=float)  # (T_f, 2)
    ax.plot(np.r_[0.0, f[:, 0]], np.r_[0.0, f[:, 1]], label="ground truth", **TRUTH)
    ax.plot(f[-1, 0], f[-1, 1], "x", ms=8, mew=2, color=TRUTH["color"], zorder=5)


def mode_colour(m: int) -> str:
    """Mode m's colour, in both figures."""
    return MODE_COLOURS[m % len(MODE_COLOURS)]


def _wrap(text: str, chars: int) -> str:
    return "\n".join(textwrap.fill(line, chars, break_long_words=True) for line in text.split("\n"))


def _fit(fig: Figure, artist, text: str, width: float) -> None:
    """Set `text` on `artist`, wrapped so that every line is at most `width` (a fraction of the
    figure's width): measured on the canvas, never clipped at the figure's edges."""
    renderer = fig.canvas.get_renderer()
    limit = width * fig.bbox.width
    chars = max(len(line) for line in text.split("\n"))
    while True:
        artist.set_text(_wrap(text, chars))
        if artist.get_window_extent(renderer).width <= limit or chars <= 12:
            return
        chars -= max(1, chars // 20)


def _fit_titles(fig: Figure, titles: list[tuple[object, str, float]]) -> None:
    """Wrap each (artist, text, width) title to fit, then lay the figure out again."""
    for _ in range(2):  # the layout moves the axes, which may change the widths available
        for artist, text, width in titles:
            _fit(fig, artist, text, width)
        fig.canvas.draw()


def _view(ax, sample: Sample, traj: np.ndarray, extra: np.ndarray | None = None) -> None:
    """Equal-aspect limits around the target's history, its future, the predictions and `extra`
    points (Fig. 4: every drawn waypoint); neighbours and lanes farther out are cut off."""
    pts = [observed_history(sample, 0), np.asarray(sample.future, float), traj.reshape(-1, 2)]
    if extra is not None:
        pts.append(np.asarray(extra, float).reshape(-1, 2))
    pts = np.concatenate([p for p in pts if len(p)])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = pts.min(0) - MARGIN_M, pts.max(0) + MARGIN_M
    centre, span = (lo + hi) / 2, max(float((hi - lo).max()), MIN_SPAN_M)
    ax.set_xlim(centre[0] - span / 2, centre[0] + span / 2)
    ax.set_ylim(centre[1] - span / 2, centre[1] + span / 2)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m, target frame)")
    ax.set_ylabel("y (m)")
    ax.grid(True, lw=0.3, color="0.9")


def scene_title(sample: Sample, label: str) -> str:
    """'<scene>, target <id> at step <c>; <weights label>' (the source named once)."""
    scene = sample.scene_id if sample.scene_id.startswith(sample.source) else f"{sample.source} {sample.scene_id}"
    return f"{scene}, target {sample.target_id} at step {sample.current_step}; {label}"


def _label_endpoints(fig: Figure, ax, ends: list[np.ndarray], texts: list[str], colours: list[str]) -> None:
    """Write each text next to its end point, in a white outline (`LABEL_HALO`), at the first of
    a few offsets where it overlaps no label written before and stays inside the axes; a label
    with no such place is left out (the legend names every mode)."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    frame = ax.get_window_extent(renderer)
    placed = []
    offsets = [(4, 3), (4, -11), (-26, 3), (-26, -11), (4, 13), (4, -21), (-26, 13), (-26, -21), (12, -4), (-36, -4)]
    for end, text, colour in zip(ends, texts, colours):
        for dx, dy in offsets:
            label = ax.annotate(text, end, xytext=(dx, dy), textcoords="offset points", fontsize=7.5,
                                color=colour, fontweight="bold", zorder=7, path_effects=LABEL_HALO)
            box = label.get_window_extent(renderer)
            inside = frame.x0 <= box.x0 and box.x1 <= frame.x1 and frame.y0 <= box.y0 and box.y1 <= frame.y1
            if inside and not any(box.overlaps(other) for other in placed):
                placed.append(box.expanded(1.1, 1.2))
                break
            label.remove()


def fig3(sample: Sample, outputs: dict[str, np.ndarray], label: str = "") -> Figure:
    """Fig. 3: the scene and the K predicted trajectories, each in its mode's colour, thicker =
    more probable, labelled with its probability at its end (and in the legend)."""
    traj, prob, _ = _check(sample, outputs)
    fig, ax = plt.subplots(figsize=(7.5, 7.5), dpi=110)
    _draw_lanes(ax, sample)
    _draw_agents(ax, sample)
    top = float(prob.max()) if prob.max() > 0 else 1.0
    by_probability = np.argsort(-prob, kind="stable")
    for m in by_probability[::-1]:  # most probable drawn last (on top)
        xy = np.vstack([[0.0, 0.0], traj[m]])  # (T_f + 1, 2), from the current position
        ax.plot(xy[:, 0], xy[:, 1], color=mode_colour(int(m)), lw=1.2 + 2.3 * prob[m] / top, zorder=4)
        ax.plot(xy[-1, 0], xy[-1, 1], "o", ms=4, color=mode_colour(int(m)), zorder=4)
    for m in by_probability:  # legend: most probable first
        ax.plot([], [], color=mode_colour(int(m)), lw=2.5, label=f"mode {m}: probability {prob[m]:.2f}")
    _draw_truth(ax, sample)
    _view(ax, sample, traj)
    ax.legend(loc="best", fontsize=7.5, framealpha=0.9)
    title_text = "Fig. 3: predictions (thicker = more probable)\n" + scene_title(sample, label)
    title = ax.set_title(title_text, fontsize=9)
    _fit(fig, title, title_text, 0.92)
    fig.tight_layout()
    _fit_titles(fig, [(title, title_text, 0.92)])
    fig.tight_layout()
    _label_endpoints(fig, ax, [traj[m, -1] for m in by_probability], [f"{prob[m]:.2f}" for m in by_probability],
                     [mode_colour(int(m)) for m in by_probability])
    return fig


def fig4(sample: Sample, outputs: dict[str, np.ndarray], label: str = "",
         threshold: float = ATTENTION_THRESHOLD) -> Figure:
    """Fig. 4: one panel per mode (most probable first), the waypoints whose attention exceeds
    `threshold`, coloured by that mode's attention on one scale for all panels."""
    traj, prob, attn = _check(sample, outputs)
    attn = np.where(np.asarray(sample.lanes_mask, bool)[None, :, None], attn, 0.0)  # (M, L, W), padding never drawn
    m_count = len(prob)
    ncols = min(3, m_count)
    nrows = -(-m_count // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.4 * ncols, 4.2 * nrows + 0.9), dpi=100, squeeze=False)
    top = float(attn.max())
    norm = Normalize(threshold, max(top, threshold * 1.0001))
    cmap = ATTENTION_CMAP
    xy = np.asarray(sample.lanes[..., :2], dtype=float)  # (L, W, 2)
    drawn = xy[np.any(attn > threshold, axis=0)]  # (n, 2): every waypoint some panel draws
    drawn = drawn[np.all(np.isfinite(drawn), axis=1)]
    scatter = None
    titles = []
    for panel, m in enumerate(np.argsort(-prob, kind="stable")):
        ax = axes.flat[panel]
        _draw_lanes(ax, sample)
        _draw_agents(ax, sample, neighbours=False)
        hot = attn[m] > threshold  # (L, W)
        order = np.argsort(attn[m][hot])  # darkest on top
        if hot.any():
            scatter = ax.scatter(xy[hot][order, 0], xy[hot][order, 1], c=attn[m][hot][order], cmap=cmap, norm=norm,
                                 s=22, edgecolors="0.3", linewidths=0.3, zorder=3,
                                 label=f"waypoints, attention > {threshold:g}")
        else:
            ax.text(0.03, 0.03, f"no waypoint above {threshold:g} (max {attn[m].max():.3g})",
                    transform=ax.transAxes, fontsize=7, color="0.3")
        line = np.vstack([[0.0, 0.0], traj[m]])  # (T_f + 1, 2)
        colour = mode_colour(int(m))
        ax.plot(line[:, 0], line[:, 1], color=colour, lw=2.2, zorder=5, label="this mode's trajectory")
        ax.plot(line[-1, 0], line[-1, 1], "o", ms=4, color=colour, zorder=5)
        _draw_truth(ax, sample)
        _view(ax, sample, traj, drawn)
        total = float(attn[m].sum())  # 1 over the present lanes' waypoints; 0 with no lane
        share = f"{attn[m][hot].sum() / total:.0%} of its attention" if total > 0 else "no attention (no lane)"
        panel_text = f"mode {m}: probability {prob[m]:.2f}\n{int(hot.sum())} waypoints > {threshold:g} hold {share}"
        titles.append((ax.set_title(panel_text, fontsize=8.5), panel_text, 0.85 / ncols))
        if panel == 0:
            ax.legend(loc="best", fontsize=6.5, framealpha=0.9)
    for ax in axes.flat[m_count:]:
        ax.axis("off")
    suptitle_text = "Fig. 4: each mode's attention over the map\n" + scene_title(sample, label)
    titles.append((fig.suptitle(suptitle_text, fontsize=10), suptitle_text, 0.9))
    for artist, text, width in titles:
        _fit(fig, artist, text, width)
    fig.tight_layout(rect=(0, 0, 0.92, 1))
    _fit_titles(fig, titles)
    fig.tight_layout(rect=(0, 0, 0.92, 1))
    if scatter is not None:
        cax = fig.add_axes((0.93, 0.15, 0.015, 0.7))
        fig.colorbar(scatter, cax=cax, label="attention (darker = more)")
    return fig


def save(fig: Figure, path: str | Path) -> Path:
    """Write `fig` as PNG or SVG (by the suffix), atomically, and close it."""
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    if fmt not in FORMATS:
        raise ValueError(f"path: expected a .png or .svg file name, got {path.name!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with atomic_path(path, what="figure") as tmp:
            fig.savefig(tmp, format=fmt)
    finally:
        plt.close(fig)
    return path


__all__ = ["ATTENTION_THRESHOLD", "FORMATS", "MODE_COLOURS", "fig3", "fig4", "mode_colour", "observed_history", "save",
           "scene_title"]
