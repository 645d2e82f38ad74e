"""`mmtp plot` and mmtp.viz: Fig. 3 and Fig. 4 exist, decode, are not blank, and draw what they say.

What is drawn is checked on the matplotlib objects against the inputs and outputs computed
here (which waypoints pass the 0.01 threshold, their colours, the shading of the modes);
the written files are decoded with PIL and checked for size and pixel variance. The real
Argoverse 2 scenario is found through MMTP_ARGOVERSE2_DIR (skipped, saying so, where unset).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.collections import PathCollection  # noqa: E402
from PIL import Image  # noqa: E402

from mmtp.cli import main  # noqa: E402
from mmtp.scenes import save_samples, stack_samples, synthetic_samples  # noqa: E402
from mmtp.spec import Config, init_weights, save_weights, small_config  # noqa: E402
from mmtp.viz import fig3, fig4, load_predictor, save, scene_samples  # noqa: E402
from mmtp.viz.figures import mode_colour, observed_history  # noqa: E402

SMALL = small_config()


def assert_figure_file(path: Path, min_side: int = 400) -> np.ndarray:
    """A PNG that decodes, is at least `min_side` pixels a side, and is not one flat colour."""
    assert path.is_file(), path
    with Image.open(path) as im:
        assert im.format == "PNG"
        pixels = np.asarray(im.convert("RGB"), dtype=float)  # (H, W, 3)
    assert min(pixels.shape[:2]) >= min_side, pixels.shape
    assert pixels.std() > 10.0, f"{path.name}: nearly blank (pixel std {pixels.std():.2f})"
    # more than the background and a few greys: the coloured layers were drawn
    colours = {tuple(c) for c in pixels.reshape(-1, 3)[:: 7].astype(int)}
    assert len(colours) > 50, f"{path.name}: only {len(colours)} colours"
    return pixels


@pytest.fixture(scope="module")
def small_case():
    predictor = load_predictor(config=SMALL, seed=1)
    sample = scene_samples("synthetic:5", SMALL)[0]
    return predictor, sample, predictor.predict(sample)


def scatters(ax) -> list[PathCollection]:
    return [c for c in ax.collections if isinstance(c, PathCollection) and c.get_array() is not None]


def test_fig4_draws_exactly_the_waypoints_above_the_threshold_coloured_by_their_attention(small_case):
    _, sample, out = small_case
    m_count, lanes_, w_count = SMALL.num_modes, SMALL.num_lanes, SMALL.waypoints_per_lane
    # an attention of our own, so the set above 0.01 is known: mode m attends to lane m, rising along it
    attn = np.zeros((m_count, lanes_, w_count))
    present = np.flatnonzero(sample.lanes_mask)
    assert len(present) >= m_count
    for m in range(m_count):
        attn[m, present[m]] = np.linspace(0.005, 0.5, w_count)  # the first waypoint stays below 0.01
    outputs = {**out, "map_attention": attn, "probabilities": np.array([0.2, 0.5, 0.3])}
    fig = fig4(sample, outputs, "test")
    axes = [ax for ax in fig.axes if ax.get_title().startswith("mode")]
    assert [ax.get_title().split("\n")[0] for ax in axes] == ["mode 1: probability 0.50", "mode 2: probability 0.30",
                                                             "mode 0: probability 0.20"]  # most probable first
    cmap_norm = None
    for ax, m in zip(axes, (1, 2, 0)):
        (sc,) = scatters(ax)
        expected = sample.lanes[present[m], 1:, :2]  # (W - 1, 2): the waypoints above 0.01
        got = np.asarray(sc.get_offsets())
        order = np.argsort(np.asarray(sc.get_array()))
        np.testing.assert_allclose(got[order], expected, atol=1e-6)
        np.testing.assert_allclose(np.sort(sc.get_array()), attn[m, present[m], 1:])
        cmap_norm = cmap_norm or (sc.norm.vmin, sc.norm.vmax)
        assert (sc.norm.vmin, sc.norm.vmax) == cmap_norm  # one scale for every panel
        rgba = sc.to_rgba(np.asarray(sc.get_array()))
        luminance = rgba[:, :3] @ [0.299, 0.587, 0.114]
        assert np.all(np.diff(luminance[np.argsort(sc.get_array())]) <= 1e-9)  # darker = more attention
        traj_line = [l for l in ax.lines if l.get_label() == "this mode's trajectory"]
        np.testing.assert_allclose(np.asarray(traj_line[0].get_xydata())[1:], out["trajectories"][m])
    assert any(ax.get_ylabel() == "attention (darker = more)" for ax in fig.axes)  # the colour bar
    matplotlib.pyplot.close(fig)


def test_fig4_ignores_attention_on_padded_lanes_and_says_when_nothing_passes(small_case):
    _, sample, out = small_case
    pad = 2
    mask = sample.lanes_mask.copy()
    mask[pad] = False  # lane slot 2 becomes padding
    sample = dataclasses.replace(sample, lanes_mask=mask)
    attn = np.full_like(out["map_attention"], 0.001)
    attn[:, pad] = 0.9  # must never be drawn
    fig = fig4(sample, {**out, "map_attention": attn}, "test")
    for ax in fig.axes:
        if ax.get_title().startswith("mode"):
            assert scatters(ax) == []
            assert any("no waypoint above 0.01" in t.get_text() for t in ax.texts)
    matplotlib.pyplot.close(fig)


def test_fig3_draws_every_mode_shaded_by_probability_and_the_scene(small_case):
    _, sample, out = small_case
    prob = np.array([0.1, 0.7, 0.2])
    fig = fig3(sample, {**out, "probabilities": prob}, "test")
    (ax,) = fig.axes
    mode_lines = [l for l in ax.lines if len(l.get_xydata()) == SMALL.future_steps + 1 and l.get_label().startswith("_")]
    assert len(mode_lines) == SMALL.num_modes
    by_mode = {}
    for line in mode_lines:
        xy = np.asarray(line.get_xydata())
        m = int(np.argmin([np.abs(xy[1:] - t).max() for t in out["trajectories"]]))
        np.testing.assert_allclose(xy[1:], out["trajectories"][m])
        by_mode[m] = line
    assert sorted(by_mode) == list(range(SMALL.num_modes))
    order = np.argsort(prob)
    widths = [by_mode[m].get_linewidth() for m in order]
    assert widths == sorted(widths)  # more probable: thicker
    for m, line in by_mode.items():  # each mode in its own colour, the one Fig. 4 uses
        assert matplotlib.colors.to_hex(line.get_color()) == matplotlib.colors.to_hex(mode_colour(m))
    legend = {t.get_text() for t in ax.get_legend().get_texts()}
    assert {"lanes (model input)", "neighbours' histories", "target's history", "ground truth"} <= legend
    truth = [l for l in ax.lines if l.get_label() == "ground truth"][0]
    np.testing.assert_allclose(np.asarray(truth.get_xydata())[1:], sample.future)
    history = [l for l in ax.lines if l.get_label() == "target's history"][0]
    np.testing.assert_allclose(history.get_xydata(), observed_history(sample, 0))
    assert ax.get_aspect() == 1.0 and "m" in ax.get_xlabel() and "m" in ax.get_ylabel()
    assert sample.scene_id in ax.get_title()
    matplotlib.pyplot.close(fig)


def test_observed_history_drops_the_encoders_zero_padding():
    sample = synthetic_samples(SMALL, 1, seed=2)[0]
    agents = sample.agents.copy()
    agents[0, :3] = 0.0  # three unobserved steps of the target
    h = observed_history(dataclasses.replace(sample, agents=agents), 0)
    np.testing.assert_allclose(h, sample.agents[0, 3:, :2])


def test_plot_on_synthetic_scenes_writes_both_pngs(tmp_path):
    config = tmp_path / "small.json"
    config.write_text(SMALL.to_json())
    for seed in (0, 7):
        assert main(["plot", f"synthetic:{seed}", "--config", str(config), "--out", str(tmp_path)]) == 0
        for fig in ("fig3", "fig4"):
            assert_figure_file(tmp_path / f"{fig}_synthetic-{seed}_0.png")


def test_plot_from_weights_and_cache_file_and_svg(tmp_path, small_case):
    weights = tmp_path / "w.npz"
    save_weights(weights, init_weights(SMALL, seed=3), SMALL)
    cache = tmp_path / "scene.npz"
    save_samples(cache, synthetic_samples(SMALL, 2, seed=4), SMALL, meta={"scene_id": "cached", "source": "synthetic"})
    assert main(["plot", str(cache), "--weights", str(weights), "--sample", "1", "--svg", "--out", str(tmp_path)]) == 0
    for fig in ("fig3", "fig4"):
        text = (tmp_path / f"{fig}_cached_1.svg").read_text()
        assert text.lstrip().startswith("<?xml") and "<svg" in text and "weights w.npz" in text.replace("&#39;", "'")
    assert main(["plot", str(cache), "--weights", str(weights), "--impl", "reference", "--out", str(tmp_path)]) == 0
    assert_figure_file(tmp_path / "fig4_cached_0.png")


def test_plot_names_bad_arguments(tmp_path, capsys):
    assert main(["plot", "synthetic:1", "--sample", "9", "--out", str(tmp_path)]) == 2
    assert "--sample" in capsys.readouterr().err
    assert main(["plot", str(tmp_path / "nothing"), "--out", str(tmp_path)]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["plot", "synthetic", "--weights", "a.npz", "--checkpoint", "b.pt"]) == 2
    with pytest.raises(ValueError, match="png or .svg"):
        save(matplotlib.pyplot.figure(), tmp_path / "x.jpg")


@pytest.mark.argoverse
def test_plot_on_the_shared_argoverse2_scenario_from_random_weights(tmp_path):
    value = os.environ.get("MMTP_ARGOVERSE2_DIR")
    if not value:
        pytest.skip("MMTP_ARGOVERSE2_DIR is not set (the variable only: set it to the folder of the real Argoverse 2 samples to run this test)")
    scenario = sorted(p for p in (Path(value) / "scenarios").iterdir() if p.is_dir())[0]
    assert main(["plot", str(scenario), "--out", str(tmp_path)]) == 0  # the paper's configuration
    figs = sorted(tmp_path.glob("*.png"))
    assert [f.name.split("_")[0] for f in figs] == ["fig3", "fig4"]
    assert all(scenario.name in f.name for f in figs)
    for f in figs:
        assert_figure_file(f)
    assert Config() == load_predictor().config


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """A checkpoint of mmtp train's trainer: the small configuration, a few steps on synthetic scenes."""
    from mmtp.torch_impl.training import TrainSettings, train

    out = tmp_path_factory.mktemp("run")
    result = train(SMALL, TrainSettings(epochs=2, batch_size=16, learning_rate=1e-3, threads=1),
                   synthetic_samples(SMALL, 48, seed=11), out_dir=out, progress=False)
    return result.best_checkpoint


def test_a_checkpoints_figures_show_that_models_own_outputs(checkpoint):
    import torch

    from mmtp.torch_impl import batch_to_tensors
    from mmtp.torch_impl.training import load_model

    predictor = load_predictor(checkpoint=checkpoint)
    assert predictor.config == SMALL and predictor.label == f"checkpoint {checkpoint.name}"
    sample = scene_samples("synthetic:9", SMALL)[0]
    drawn = predictor.predict(sample)
    model = load_model(checkpoint)
    with torch.no_grad():
        own = model.forward_batch(batch_to_tensors(stack_samples([sample]), config=SMALL))
    for key in ("trajectories", "probabilities", "map_attention"):
        np.testing.assert_allclose(drawn[key], own[key][0].double().numpy(), rtol=1e-6, atol=1e-7)


@pytest.mark.argoverse
def test_plot_on_the_shared_argoverse2_scenario_from_a_trained_checkpoint(tmp_path, checkpoint):
    value = os.environ.get("MMTP_ARGOVERSE2_DIR")
    if not value:
        pytest.skip("MMTP_ARGOVERSE2_DIR is not set (the variable only: set it to the folder of the real Argoverse 2 samples to run this test)")
    scenario = sorted(p for p in (Path(value) / "scenarios").iterdir() if p.is_dir())[0]
    assert main(["plot", str(scenario), "--checkpoint", str(checkpoint), "--out", str(tmp_path)]) == 0
    figs = sorted(tmp_path.glob("*.png"))
    assert [f.name.split("_")[0] for f in figs] == ["fig3", "fig4"]
    for f in figs:
        assert_figure_file(f)


@pytest.mark.argoverse
def test_one_sample_of_a_sensor_log_is_encoded_alone_and_equals_that_of_the_whole_log():
    from mmtp.viz.inputs import scene_sample

    value = os.environ.get("MMTP_ARGOVERSE2_DIR")
    if not value:
        pytest.skip("MMTP_ARGOVERSE2_DIR is not set (the variable only: set it to the folder of the real Argoverse 2 samples to run this test)")
    log = sorted(p for p in (Path(value) / "sensor_logs").iterdir() if p.is_dir())[0]
    every = scene_samples(log, SMALL)
    assert len(every) > 10
    for index in (0, len(every) // 2, len(every) - 1):
        one = scene_sample(log, SMALL, index)
        assert (one.target_id, one.current_step) == (every[index].target_id, every[index].current_step)
        for key in ("agents", "agents_mask", "lanes", "lane_attributes", "lanes_mask", "future"):
            np.testing.assert_array_equal(getattr(one, key), getattr(every[index], key))
    with pytest.raises(ValueError, match=f"--sample: expected an integer in 0..{len(every) - 1}"):
        scene_sample(log, SMALL, len(every))
