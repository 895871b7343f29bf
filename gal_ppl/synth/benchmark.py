"""The ``toys`` benchmark: 142 rendered tabletop scenes and about 1000 described target sets.

It stands in for the Kinect data of Matuszek et al. (ICML 2012), which is not public, at the
paper's sizes (142 scenes, about 1000 examples). Each scene is a random layout
(:mod:`gal_ppl.synth.layout`) rendered by the virtual Kinect (:mod:`gal_ppl.synth.render`);
every object keeps at least ``MIN_VALID_DEPTH`` valid depth pixels (objects below are
dropped and the frame rendered again; a layout left with fewer than 3 objects is drawn
again). Each example points at the set ``G`` of *all* the scene's objects that have a colour,
a shape, or both, and describes it (:mod:`gal_ppl.synth.sentences`), so ``G`` is never empty.

Randomness: scene ``i`` draws from its own streams, children of ``SeedSequence(seed)``
(layout, sensor, language), so scene ``i`` is the same whatever the number of scenes and
whatever scene ``i - 1`` drew. The output is byte-identical for a seed.

``benchmark="kinect-hard"`` renders the scenes with :mod:`gal_ppl.synth.kinect_hard` (a worse
sensor, clutter) and describes them with :mod:`gal_ppl.synth.kinect_language`; ``toys`` is
unchanged by it (``tests/test_kinect_toys_frozen.py``).
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gal_ppl.data.io import save_dataset
from gal_ppl.data.model import Dataset, Example, Scene, SceneObject
from gal_ppl.data.rgbd import write_color, write_depth, write_labels
from gal_ppl.errors import GalError
from gal_ppl.synth import kinect_hard, kinect_language, sentences
from gal_ppl.synth.attributes import ATTRIBUTES
from gal_ppl.synth.layout import LayoutConfig, sample_layout
from gal_ppl.synth.render import SceneGeometry, SensorConfig, render

GENERATOR_VERSION = 1
DEFAULT_SCENES = 142
DEFAULT_EXAMPLES_PER_SCENE = 7
MIN_VALID_DEPTH = 200
#: probabilities of describing G by its colour only, its shape only, or both
KIND_PROBS = {"C": 0.3, "S": 0.3, "B": 0.4}


def data_home() -> Path:
    """The user data folder: ``$GAL_DATA_HOME``, else ``$XDG_DATA_HOME/gal-ppl``, else
    ``~/.local/share/gal-ppl``."""
    if os.environ.get("GAL_DATA_HOME"):
        return Path(os.environ["GAL_DATA_HOME"]).expanduser()
    xdg = os.environ.get("XDG_DATA_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".local" / "share"
    return base / "gal-ppl"


def default_benchmark_path() -> Path:
    return data_home() / "toys"


BENCHMARKS = ("toys", "toys-relations", "kinect-hard", "toys-counting")
#: ``toys-counting``'s extractor parameters (``config["features"]``): the shape channel with its
#: extents and ratios binned, as ``kinect-hard``'s, so that a linear classifier can pick the
#: arch's band of height / width between the brick's and the cube's (one wrong object breaks a
#: count's or a coordination's set; docs/experiments.md, "the binned shape extents on
#: toys-counting"); and the colour channel without brightness (``colour="chromatic"``), so that
#: a start fitted on a few blocks of a colour does not read a brighter one as another colour
#: (docs/experiments.md, "2026-12-24 (89)"). ``toys-relations`` records none.
COUNTING_FEATURES = {"fast": {"bins": True, "colour": "chromatic"}}
#: ``toys-counting``'s size measurement (``config["size_measurement"]``, the ``size`` block that
#: ``bigger`` reads): each object's box completed by symmetry about its top's centre, which orders
#: 0.99 of the pairs the truth decides where the table-axis box of the visible points orders 0.80
#: (a sphere's or a triangle's visible half) and, with the counting protocol's replay of the
#: labelled objects, was at or above the protocol before on every validation run
#: (docs/experiments.md, section "(87)").
#: A data set that names none, a user's or one generated before, keeps ``"table-box"``.
COUNTING_SIZE_MEASUREMENT = "completed-obb"


def generator_config(scenes: int, seed: int, examples_per_scene: int, benchmark: str = "toys") -> dict:
    """What makes the benchmark: recorded in ``dataset.json`` and compared by the cache."""
    if benchmark not in BENCHMARKS:
        raise GalError(f"unknown benchmark {benchmark!r}; known: {list(BENCHMARKS)}")
    if benchmark == "kinect-hard":
        return {**generator_config(scenes, seed, examples_per_scene), "kinect_hard": kinect_hard.config(),
                "segmentation": dict(kinect_hard.SEGMENTATION),
                "features": {k: dict(v) for k, v in kinect_hard.FEATURES.items()}}
    if benchmark == "toys-counting":
        from gal_ppl.synth import counting  # noqa: PLC0415  loads torch (gal_ppl.perception's __init__): only the relational benchmarks pay for it

        return {**generator_config(scenes, seed, examples_per_scene, "toys-relations"),
                "counting": counting.config(), "features": {k: dict(v) for k, v in COUNTING_FEATURES.items()},
                "size_measurement": COUNTING_SIZE_MEASUREMENT}
    if benchmark != "toys":
        from gal_ppl.synth import relational  # noqa: PLC0415  loads torch (gal_ppl.perception's __init__): only the relational benchmarks pay for it
        from gal_ppl.synth.relations import RelationConfig  # noqa: PLC0415  loads torch (gal_ppl.perception's __init__): only the relational benchmarks pay for it

        return {**generator_config(scenes, seed, examples_per_scene), "relational": relational.config(),
                "relations": RelationConfig().to_json()}
    return {"generator": "gal_ppl.synth.benchmark", "generator_version": GENERATOR_VERSION,
            "scenes": int(scenes), "seed": int(seed), "examples_per_scene": int(examples_per_scene),
            "min_valid_depth_pixels": MIN_VALID_DEPTH, "kind_probs": KIND_PROBS,
            "layout": LayoutConfig().to_json(), "sensor": SensorConfig().to_json(),
            "sentences": {"p_filler_before": sentences.P_FILLER_BEFORE,
                          "p_filler_after": sentences.P_FILLER_AFTER,
                          "p_disfluency": sentences.P_DISFLUENCY, "p_typo": sentences.P_TYPO,
                          "p_canonical_word": sentences.P_CANONICAL,
                          "frames": sum(len(v) for v in sentences.FRAMES.values())}}


def render_scene(ss: np.random.SeedSequence, max_layouts: int = 50) -> tuple:
    """Draw and render one scene from its seed sequence: ``(layout, kept objects, frame,
    info)`` with every kept object at ``MIN_VALID_DEPTH`` valid depth pixels or more."""
    ss_layout, ss_sensor = ss.spawn(2)
    rng_l, rng_s = np.random.default_rng(ss_layout), np.random.default_rng(ss_sensor)
    dropped = 0
    for attempt in range(max_layouts):
        lay = sample_layout(rng_l)
        objs = list(lay.objects)
        while len(objs) >= 3:
            geom = SceneGeometry(camera=lay.camera, objects=[(o.mesh, o.albedo) for o in objs],
                                 table=lay.table, lighting=lay.lighting)
            frame = render(geom, rng_s)
            valid = np.isfinite(frame["depth"])
            lab = frame["labels"]
            counts = np.bincount(lab[valid].ravel(), minlength=len(objs) + 1)[1:]
            if (counts >= MIN_VALID_DEPTH).all():
                visible = np.bincount(lab.ravel(), minlength=len(objs) + 1)[1:]
                info = {"layout_attempts": attempt + 1, "dropped_objects": dropped}
                return lay, objs, frame, counts, visible, info
            dropped += int((counts < MIN_VALID_DEPTH).sum())
            objs = [o for o, c in zip(objs, counts) if c >= MIN_VALID_DEPTH]
    raise GalError(f"could not draw a scene with 3 objects of {MIN_VALID_DEPTH} valid depth pixels "
                   f"in {max_layouts} layouts")


def _round(x, nd: int = 6):
    return [round(float(v), nd) for v in x]


def choose_descriptions(rng: np.random.Generator, objects: list[SceneObject], k: int) -> list[tuple]:
    """``k`` descriptions ``(color or None, shape or None)`` that some object of the scene
    fits; distinct while the scene has unused ones."""
    cand = {"C": sorted({(o.attributes["color"], None) for o in objects}),
            "S": sorted({(None, o.attributes["shape"]) for o in objects}),
            "B": sorted({(o.attributes["color"], o.attributes["shape"]) for o in objects})}
    used: set[tuple] = set()
    kinds, probs = list(KIND_PROBS), np.array(list(KIND_PROBS.values()))
    out = []
    for _ in range(k):
        kind = kinds[int(rng.choice(len(kinds), p=probs / probs.sum()))]
        fresh = [c for c in cand[kind] if c not in used]
        if not fresh:
            fresh = [c for kk in kinds for c in cand[kk] if c not in used] or cand[kind]
        d = fresh[int(rng.integers(0, len(fresh)))]
        used.add(d)
        out.append(d)
    return out


def make_examples(rng: np.random.Generator, scene: Scene, k: int, first_index: int,
                  describe=None) -> list[Example]:
    """``k`` examples about ``scene``: target G = every object with the described attributes,
    described by ``describe`` (default :func:`gal_ppl.synth.sentences.describe`)."""
    describe = describe or sentences.describe
    out = []
    for j, (color, shape) in enumerate(choose_descriptions(rng, scene.objects, k)):
        named = [a for a in (color, shape) if a]
        target = tuple(o.id for o in scene.objects if all(o.has(a) for a in named))
        sentence, words = describe(rng, color, shape, plural=len(target) > 1)
        labels = {o.id: {a: o.has(a) for a in named} for o in scene.objects}
        out.append(Example(id=f"e{first_index + j:04d}", scene=scene.id, sentence=sentence, target=target,
                           logical_form=sentences.logical_form(color, shape), labels=labels,
                           words=words, attributes=tuple(named)))
    return out


def build_scene(scene_id: str, ss: np.random.SeedSequence, folder: Path, benchmark: str = "toys") -> Scene:
    """Render scene ``scene_id``, write its PNGs into ``folder``, return the scene (no JSON).
    ``benchmark="kinect-hard"`` renders it with :mod:`gal_ppl.synth.kinect_hard`."""
    return build_scene_geometry(scene_id, ss, folder, benchmark)[0]


def build_scene_geometry(scene_id: str, ss: np.random.SeedSequence, folder: Path,
                         benchmark: str = "toys") -> tuple[Scene, list]:
    """:func:`build_scene` and the placed objects (world meshes) of its kept objects, in order."""
    materials = None
    if benchmark == "kinect-hard":
        lay, objs, frame, counts, visible, info, materials = kinect_hard.render_scene(ss)
    else:
        lay, objs, frame, counts, visible, info = render_scene(ss)
    objects = []
    for k, (o, n_valid, n_vis) in enumerate(zip(objs, counts, visible), start=1):
        oinfo = {"size": _round(o.mesh.size), "position": list(o.position), "yaw_deg": o.yaw_deg,
                 "hsv": list(o.hsv), "albedo": _round(o.albedo), "valid_depth_pixels": int(n_valid),
                 "visible_pixels": int(n_vis)}
        if materials is not None:
            oinfo["material"] = materials[k - 1]
        objects.append(SceneObject(id=f"o{k}", label=k, attributes={"color": o.color, "shape": o.shape},
                                   info=oinfo))
    folder.mkdir(parents=True, exist_ok=True)
    paths = {k: folder / f"{scene_id}.{k}.png" for k in ("color", "depth", "labels")}
    write_color(paths["color"], frame["rgb"])
    write_depth(paths["depth"], frame["depth"])
    write_labels(paths["labels"], frame["labels"])
    t = lay.table
    scene_info = {"camera": lay.info["camera"], "light": lay.lighting.to_json(),
                  "table": {"kind": t["kind"], "albedo": _round(t["albedo"]), "texture": round(t["texture"], 6)},
                  "missing_depth_fraction": round(float(np.isnan(frame["depth"]).mean()), 6), **info}
    return Scene(id=scene_id, objects=objects, camera=lay.camera, color_path=paths["color"],
                 depth_path=paths["depth"], labels_path=paths["labels"], info=scene_info), objs


def relational_scene(scene_id: str, ss: np.random.SeedSequence, folder: Path, sizes: bool = False) -> Scene:
    """:func:`build_scene` with the ground-truth relations of its geometry
    (:func:`gal_ppl.synth.relations.geometric_relations`); with ``sizes`` also ``bigger``
    from the objects' true extents (:func:`gal_ppl.synth.relations.size_relations`)."""
    from gal_ppl.perception.segment import convex_hull_2d  # noqa: PLC0415  loads torch (gal_ppl.perception's __init__): only the relational benchmarks pay for it
    from gal_ppl.synth.relations import geometric_relations  # noqa: PLC0415  loads torch (gal_ppl.perception's __init__): only the relational benchmarks pay for it

    scene, objs = build_scene_geometry(scene_id, ss, folder)
    hulls = [convex_hull_2d(o.mesh.vertices[:, :2]) for o in objs]
    centres = np.array([o.position[:2] for o in objs])
    true, unsure = geometric_relations(scene.object_ids, centres, hulls, scene.camera.pose)
    if sizes:
        from gal_ppl.synth.relations import size_relations  # noqa: PLC0415  loads torch (gal_ppl.perception's __init__): only the relational benchmarks pay for it

        st, su = size_relations(scene.object_ids, [o.mesh.size for o in objs])
        true, unsure = {**true, **st}, {**unsure, **su}
    return replace(scene, relations=true, relations_unsure=unsure)


def generate_dataset(folder: Path, scenes: int = DEFAULT_SCENES, seed: int = 0,
                     examples_per_scene: int = DEFAULT_EXAMPLES_PER_SCENE, progress: bool = True,
                     benchmark: str = "toys") -> Dataset:
    """Generate the benchmark into ``folder`` in place (see :func:`generate_benchmark`).
    ``benchmark="toys-relations"`` renders the same scenes and describes them with relations
    and negation (:mod:`gal_ppl.synth.relational`)."""
    if scenes < 1 or examples_per_scene < 1:
        raise GalError("need at least one scene and one example per scene")
    cfg = generator_config(scenes, seed, examples_per_scene, benchmark)  # checks the name

    root = np.random.SeedSequence(int(seed))
    children = root.spawn(int(scenes))
    out_scenes: dict[str, Scene] = {}
    examples: list[Example] = []
    compared: list[Example] = []
    width = max(3, len(str(scenes - 1)))
    for i in tqdm(range(scenes), desc=f"generating {benchmark}", unit="scene", disable=not progress):
        sid = f"s{i:0{width}d}"
        ss_scene, ss_text = children[i].spawn(2)
        if benchmark in ("toys", "kinect-hard"):
            scene = build_scene(sid, ss_scene, folder / "scenes", benchmark)
            describe = kinect_language.describe if benchmark == "kinect-hard" else None
            examples += make_examples(np.random.default_rng(ss_text), scene, examples_per_scene, len(examples),
                                      describe)
        else:
            from gal_ppl.synth import counting, relational  # noqa: PLC0415  loads torch (gal_ppl.perception's __init__): only the relational benchmarks pay for it

            counts = benchmark == "toys-counting"
            scene = relational_scene(sid, ss_scene, folder / "scenes", sizes=counts)
            make = counting.make_examples if counts else relational.make_examples
            examples += make(np.random.default_rng(ss_text), scene, examples_per_scene, len(examples))
            if counts:   # size comparisons from a stream of their own: the other statements stay as they were
                compared += counting.comparison_examples(np.random.default_rng(ss_text.spawn(1)[0]), scene,
                                                         examples_per_scene, len(compared))
        out_scenes[sid] = scene
    examples += compared
    attrs = dict(ATTRIBUTES)
    if benchmark in ("toys-relations", "toys-counting"):
        from gal_ppl.synth import counting, relational  # noqa: PLC0415  loads torch (gal_ppl.perception's __init__): only the relational benchmarks pay for it

        attrs = counting.attributes() if benchmark == "toys-counting" else relational.attributes()
    ds = Dataset(scenes=out_scenes, examples=examples, attributes=attrs, seed=int(seed), config=cfg,
                 name=benchmark)
    if benchmark == "toys-counting":
        ds.channels = counting.channels()
    save_dataset(ds, folder)
    return ds


def is_complete(path: str | Path, config: dict | None = None) -> bool:
    """True when ``path`` holds a finished benchmark (with ``config``, if given): dataset.json
    readable, every scene's JSON and PNGs present, examples.jsonl present."""
    path = Path(path)
    try:
        meta = json.loads((path / "dataset.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    if config is not None and meta.get("config") != json.loads(json.dumps(config)):
        return False
    if not (path / "examples.jsonl").is_file():
        return False
    for sid in meta.get("scenes", []):
        for suffix in (".json", ".color.png", ".depth.png", ".labels.png"):
            if not (path / "scenes" / f"{sid}{suffix}").is_file():
                return False
    return bool(meta.get("scenes"))


def generate_benchmark(out: str | Path, scenes: int = DEFAULT_SCENES, seed: int = 0, progress: bool = True,
                       examples_per_scene: int = DEFAULT_EXAMPLES_PER_SCENE, overwrite: bool = False,
                       benchmark: str = "toys") -> Path:
    """Generate the ``toys`` benchmark into the folder ``out`` and return it.

    The data is written to a temporary folder beside ``out`` and renamed into place at the
    end, so ``out`` is never a half-written benchmark. An existing non-empty ``out`` is an
    error unless ``overwrite``.
    """
    out = Path(out).expanduser().absolute()
    if out.exists() and not overwrite and (not out.is_dir() or any(out.iterdir())):
        raise GalError(f"{out} exists and is not empty (use --force to replace it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        generate_dataset(tmp, scenes=scenes, seed=seed, examples_per_scene=examples_per_scene,
                         progress=progress, benchmark=benchmark)
        old = None
        if out.exists():
            old = out.parent / f".{out.name}.old-{uuid.uuid4().hex[:8]}"
            os.replace(out, old)
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out


def ensure_benchmark(path: str | Path, scenes: int = DEFAULT_SCENES, seed: int = 0,
                     examples_per_scene: int = DEFAULT_EXAMPLES_PER_SCENE, progress: bool = True,
                     announce=None, benchmark: str = "toys") -> Path:
    """The benchmark of these settings in ``path``: reused when complete, else (re)generated
    (missing, incomplete, other settings, or another generator version). ``announce`` (e.g.
    ``print``) is told which of the two happens."""
    path = Path(path)
    cfg = generator_config(scenes, seed, examples_per_scene, benchmark)
    if is_complete(path, cfg):
        if announce:
            announce(f"reusing the benchmark in {path}")
        return path
    if announce:
        announce(f"rendering {scenes} scenes into {path} ...")
    try:
        return generate_benchmark(path, scenes, seed, progress=progress,
                                  examples_per_scene=examples_per_scene, overwrite=True, benchmark=benchmark)
    except OSError:
        if is_complete(path, cfg):  # another process finished it first
            return path
        raise


def ensure_default_benchmark(progress: bool = True) -> Path:
    """The default ``toys`` benchmark (142 scenes, seed 0) in the user data folder,
    generated first if it is missing, incomplete, or made by another generator version."""
    return ensure_benchmark(default_benchmark_path(), DEFAULT_SCENES, 0, progress=progress)
