"""Real and synthetic scenes -> the model's input batches.

    from mmtp.scenes import load_scenario, encode_scene, stack_samples
    scene = load_scenario("../shared/data/argoverse2/scenarios/0a1e6f0a-...")
    batch = stack_samples(encode_scene(scene, Config()))          # mmtp.spec.batch layout

    from mmtp.scenes import synthetic_batch                       # the embedded default
    batch = synthetic_batch(Config(), n=64, seed=0)

Modules, one concept each:
    frame         the target-centred frame and its inverse
    lanes         polyline resampling, centrelines from boundaries, turn direction, distances
    map_protocol  the map protocol (Lane, LaneMap) and the query-ready LaneSet
    scene         Tracks + map: the common form every loader produces
    kinematics    velocities and headings for sources without them
    tables        row tables -> track grids (columns, first-appearance order, one row per step)
    encoding      the single encoder: scene + target + step -> Sample
    argoverse2    Argoverse 2 scenario parquet + map JSON
    sensor_logs   Argoverse 2 sensor logs (annotations, ego poses, map)
    argoverse1    Argoverse 1 CSVs, and the Argoverse 1 map through the protocol
    synthetic     the seeded synthetic generator
    writers       scenes written back in the loaders' formats (tests, demos)
    reader        what a dataset reader is: its kind, which paths are its items, how to load one
    sources       the one table of readers (READERS, register_reader): what a path holds, loading any item
    cache         the cache file format: one scenario's samples in one .npz, written atomically
    pipeline      a folder of items -> a folder of cache files, resumable and parallel
    dataset       torch Dataset and collate (the only module that imports torch)
    cli           `mmtp scenes inspect` / `mmtp scenes encode`

Nothing here imports torch (except `dataset`) or pyarrow until a loader needs it.
Every encoding choice is documented in docs/scenes.md.
"""

from .argoverse1 import Argoverse1Map, load_argoverse1
from .argoverse2 import load_av2_map, load_scenario
from .cache import load_samples, save_samples
from .encoding import (WINDOWS, EncodingOptions, Sample, SceneEncoder, encode_sample, encode_scene, stack_samples,
                       windows_config)
from .frame import Frame, wrap_angle
from .map_protocol import Lane, LaneMap, LaneSet
from .pipeline import encode_dataset
from .scene import DYNAMIC_TYPES, OBJECT_TYPES, Scene, Tracks
from .sensor_logs import load_sensor_log
from .reader import Reader
from .sources import READERS, SourceItem, detect, discover, load_item, register_reader
from .synthetic import generate_scene, synthetic_batch, synthetic_samples

__all__ = [
    "Argoverse1Map", "DYNAMIC_TYPES", "EncodingOptions", "Frame", "Lane", "LaneMap", "LaneSet", "OBJECT_TYPES",
    "READERS", "Reader", "Sample", "Scene", "SceneEncoder", "SourceItem", "Tracks", "WINDOWS", "detect", "discover",
    "encode_dataset", "encode_sample", "encode_scene", "generate_scene", "load_argoverse1", "load_av2_map",
    "load_item", "load_samples", "load_scenario", "load_sensor_log", "register_reader", "save_samples",
    "stack_samples", "synthetic_batch", "synthetic_samples", "windows_config", "wrap_angle",
]
