"""The figures show what they are for, on the three kinds of scene: a synthetic junction, a
sensor log (long ids in the title) and an Argoverse 2 scenario.

- every piece of text lies inside the canvas (titles wrap; nothing is clipped);
- Fig. 4: every waypoint drawn (attention above the threshold) lies inside its panel's
  axes, including one planted on the farthest waypoint of the map; each panel's title
  states the share of that mode's attention its drawn waypoints hold, which equals the
  share computed here from the outputs;
- Fig. 3: every mode is in the legend with its probability, labels at the trajectories' ends
  do not overlap; each mode has one colour, the same in Fig. 3 and Fig. 4.

The weights are the suite's seed 3 pushed large (attention logits x9): random weights of
the paper's size spread the attention almost uniformly (1/400 a waypoint, below the 0.01
threshold), which would leave nothing to check.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from matplotlib.colors import to_hex  # noqa: E402
from matplotlib.text import Text  # noqa: E402

from mmtp.conformance.checks.base import scaled_weights  # noqa: E402
from mmtp.spec import Config  # noqa: E402
from mmtp.viz import ATTENTION_THRESHOLD, fig3, fig4  # noqa: E402
from mmtp.viz.figures import mode_colour  # noqa: E402
from mmtp.viz.inputs import scene_sample  # noqa: E402
from mmtp.viz.model import Predictor  # noqa: E402

LOG = "sensor_logs/3b3570b4-7b0b-3268-a571-b0889dbf40b6"
SCENARIO = "scenarios/0a1e6f0a-1817-4a98-b02e-db8c9327d151"


def _scene(kind: str) -> str:
    if kind == "synthetic":
        return "synthetic:4"
    data = os.environ.get("MMTP_ARGOVERSE2_DIR")
    if not data:
        pytest.skip("MMTP_ARGOVERSE2_DIR is not set: this figure draws a real Argoverse 2 "
                    f"{'sensor log' if kind == 'log' else 'scenario'}")
    path = Path(data) / (LOG if kind == "log" else SCENARIO)
    if not path.exists():
        pytest.skip(f"MMTP_ARGOVERSE2_DIR is set to {data!r}, but {path.relative_to(data)} is not in it")
    return str(path)


@pytest.fixture(scope="module")
def predictor():
    config = Config()
    return Predictor(scaled_weights(config, 3), config, "the suite's scaled weights (seed 3)", impl="reference")


def _planted(sample, outputs):
    """The outputs with mode 0's attention moved to the farthest present waypoint (half of it)."""
    out = {k: np.array(v) for k, v in outputs.items()}
    xy = np.asarray(sample.lanes[..., :2], float)  # (L, W, 2)
    distance = np.where(np.asarray(sample.lanes_mask, bool)[:, None], np.hypot(xy[..., 0], xy[..., 1]), -1.0)
    far = np.unravel_index(np.argmax(distance), distance.shape)
    out["map_attention"][0] *= 0.5
    out["map_attention"][0][far] += 0.5
    return out, xy[far]


def _drawn_texts(fig):
    """Every text the figure draws: titles, labels, legends, annotations, the tick labels in view."""
    texts = list(fig.texts)
    for ax in fig.axes:
        texts += [ax.title, ax._left_title, ax._right_title, ax.xaxis.label, ax.yaxis.label, *ax.texts]
        if ax.get_legend() is not None:
            texts += ax.get_legend().get_texts()
        for axis, (lo, hi) in ((ax.xaxis, ax.get_xlim()), (ax.yaxis, ax.get_ylim())):
            lo, hi = min(lo, hi), max(lo, hi)
            texts += [tick.label1 for tick in axis.get_major_ticks() if lo <= tick.get_loc() <= hi]
    return [t for t in texts if isinstance(t, Text) and t.get_visible() and t.get_text().strip()]


def _texts_inside_canvas(fig):
    """The texts that reach outside the canvas (empty when none does)."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    canvas = fig.bbox
    outside = []
    for text in _drawn_texts(fig):
        box = text.get_window_extent(renderer)
        if box.x0 < canvas.x0 - 0.5 or box.x1 > canvas.x1 + 0.5 or box.y0 < canvas.y0 - 0.5 or box.y1 > canvas.y1 + 0.5:
            outside.append((text.get_text(), box.bounds))
    return outside


@pytest.mark.parametrize("kind", ["synthetic", "log", "scenario"])
def test_figures_keep_text_inside_and_show_all_the_attention(kind, predictor):
    sample = scene_sample(_scene(kind), predictor.config, 0)
    outputs, far_point = _planted(sample, predictor.predict(sample))
    prob, attn = outputs["probabilities"], outputs["map_attention"]
    attn = np.where(np.asarray(sample.lanes_mask, bool)[None, :, None], attn, 0.0)

    # Fig. 4
    figure = fig4(sample, outputs, predictor.label)
    assert not _texts_inside_canvas(figure), _texts_inside_canvas(figure)
    panels = [ax for ax in figure.axes if ax.get_title()]
    order = np.argsort(-prob, kind="stable")
    assert len(panels) == len(prob)
    xy = np.asarray(sample.lanes[..., :2], float)
    for ax, m in zip(panels, order):
        title = ax.get_title().replace("\n", " ")
        assert title.startswith(f"mode {m}: probability {prob[m]:.2f}"), title
        hot = attn[m] > ATTENTION_THRESHOLD
        share = attn[m][hot].sum() / attn[m].sum()
        assert re.search(rf"{int(hot.sum())} waypoints > {ATTENTION_THRESHOLD:g} hold {share:.0%} of its attention",
                         title), title
        (lo_x, hi_x), (lo_y, hi_y) = ax.get_xlim(), ax.get_ylim()
        for point in xy[hot]:
            assert lo_x <= point[0] <= hi_x and lo_y <= point[1] <= hi_y, (m, point, ax.get_xlim(), ax.get_ylim())
        lines = [line for line in ax.get_lines() if line.get_label() == "this mode's trajectory"]
        assert [to_hex(line.get_color()) for line in lines] == [to_hex(mode_colour(int(m)))]
    (lo_x, hi_x), (lo_y, hi_y) = panels[list(order).index(0)].get_xlim(), panels[list(order).index(0)].get_ylim()
    assert lo_x <= far_point[0] <= hi_x and lo_y <= far_point[1] <= hi_y, "the farthest attended waypoint is off the view"
    drawn = sum(int((a > ATTENTION_THRESHOLD).sum()) for a in attn)
    assert drawn > len(prob), "too little attention above the threshold to check anything"

    # Fig. 3
    figure = fig3(sample, outputs, predictor.label)
    assert not _texts_inside_canvas(figure), _texts_inside_canvas(figure)
    (ax,) = figure.axes
    legend = {t.get_text(): to_hex(h.get_color()) for t, h in zip(ax.get_legend().get_texts(), ax.get_legend().legend_handles)}
    for m in range(len(prob)):
        assert legend.get(f"mode {m}: probability {prob[m]:.2f}") == to_hex(mode_colour(m)), legend
    renderer = figure.canvas.get_renderer()
    labels = [t for t in ax.texts if re.fullmatch(r"\d\.\d\d", t.get_text())]
    assert labels, "no probability is written at a trajectory's end"
    boxes = [t.get_window_extent(renderer) for t in labels]
    assert not [(i, j) for i in range(len(boxes)) for j in range(i) if boxes[i].overlaps(boxes[j])]
    assert len(set(map(to_hex, (mode_colour(m) for m in range(len(prob)))))) == len(prob)
