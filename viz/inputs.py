"""What a figure draws from: a SCENE argument -> the encoded samples the model sees.

SCENE is anything `mmtp scenes` reads, or a cache file it wrote:

    synthetic / synthetic:SEED      a generated junction (mmtp.scenes.synthetic)
    an Argoverse 2 scenario folder or its scenario_*.parquet
    an Argoverse 2 sensor-log folder
    an Argoverse 1 CSV (needs a map: not supported here)
    a cache file (.npz) written by `mmtp scenes encode`

Scenes are encoded with the model's `Config` (its history/future windows and lane counts) and
the default `EncodingOptions` (the focal track at the source's current step where the source
has them), through `mmtp.scenes`' one encoder, so the figure shows exactly the model's input.
"""

from __future__ import annotations

from pathlib import Path

from mmtp.scenes import Sample, SceneEncoder, load_samples
from mmtp.scenes.sources import detect, discover, load_item
from mmtp.spec import Config


def _source(scene: str | Path, config: Config):
    """The samples of a cache file (a list), or the `SceneEncoder` of any other SCENE."""
    text = str(scene)
    path = Path(text)
    if path.is_file() and path.suffix == ".npz":
        samples = load_samples(path)
        got = {"history_steps": samples[0].agents.shape[1] if samples else None,
               "future_steps": samples[0].future.shape[0] if samples else None}
        want = {"history_steps": config.history_steps, "future_steps": config.future_steps}
        if samples and got != want:
            raise ValueError(f"scene {text}: the cache holds windows {got}, the model expects {want}; "
                             f"re-encode it with the model's configuration")
        return samples
    kind = detect(text)
    if kind is None:
        if not path.exists():
            raise FileNotFoundError(f"scene {text}: no such file or folder (expected synthetic[:SEED], an "
                                    f"Argoverse 2 scenario or sensor log, or a cache .npz)")
        items = list(discover(text))
        if len(items) != 1:
            raise ValueError(f"scene {text}: expected one scenario, sensor log or cache file, found "
                             f"{len(items)} items; name one of them")
        item = items[0]
    else:
        item = next(iter(discover(text)))
    if item.kind == "argoverse1":
        raise ValueError(f"scene {text}: Argoverse 1 CSVs need their map (mmtp scenes encode --av1-map); "
                         f"encode it to a cache file and plot that")
    return SceneEncoder(load_item(item, config), config)


def _none(scene, config: Config) -> ValueError:
    return ValueError(f"scene {scene}: no sample for the model's windows ({config.history_steps} history and "
                      f"{config.future_steps} future steps)")


def scene_samples(scene: str | Path, config: Config) -> list[Sample]:
    """Every sample of SCENE (see the module docstring), encoded for `config`.

    Raises ValueError (or FileNotFoundError) naming SCENE when it is none of those, holds
    several scenes, or gives no sample for the configuration's windows.
    """
    source = _source(scene, config)
    samples = source if isinstance(source, list) else source.samples()
    if not samples:
        raise _none(scene, config)
    return samples


def scene_sample(scene: str | Path, config: Config, index: int = 0) -> Sample:
    """Sample `index` of SCENE, encoding only that one (a sensor log has thousands); errors as
    `scene_samples`, and a ValueError naming --sample and the valid range."""
    source = _source(scene, config)
    if isinstance(source, list):
        if not source:
            raise _none(scene, config)
        return source[_index(index, len(source), scene)]
    pairs = source.selection()  # (track, step) of every sample, in scene_samples' order
    if not pairs:
        raise _none(scene, config)
    return source.sample(*pairs[_index(index, len(pairs), scene)])


def _index(index: int, count: int, scene) -> int:
    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < count:
        raise ValueError(f"--sample: expected an integer in 0..{count - 1} for {scene}, got {index!r}")
    return index


__all__ = ["scene_sample", "scene_samples"]
