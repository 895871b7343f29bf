"""gal predict: which objects does a sentence describe? (argmax_G P(G | x, O))"""

from __future__ import annotations

import math
from pathlib import Path

from gal_ppl.commands._common import (
    add_force,
    add_inference,
    add_presuppose,
    optional_out,
    positive_int,
    strategy_and_model,
)
from gal_ppl.data.files import dumps_json
from gal_ppl.data.io import read_scene
from gal_ppl.data.outputs import save_picture
from gal_ppl.errors import DataError, GalError
from gal_ppl.viz import draw_objects, draw_relations, draw_table, model_world, object_table, pair_text, relied_pairs

HELP = "select the objects of a scene that a sentence describes"
DESCRIPTION = ("Object selection: argmax over sets G of P(G | x, O). SCENE is a scene JSON of a "
               "dataset (DATA/scenes/<id>.json) or a PCD/PLY point cloud, which is segmented first.")


def add_arguments(p):
    p.add_argument("model", metavar="MODEL")
    p.add_argument("scene", metavar="SCENE", help="DATA/scenes/<id>.json, or a .pcd/.ply point cloud")
    p.add_argument("sentence")
    add_inference(p)
    add_presuppose(p)
    p.add_argument("--beam", type=positive_int, default=None)
    p.add_argument("--top", type=positive_int, default=5, help="logical forms to show (default 5)")
    p.add_argument("--json", action="store_true")
    p.add_argument("-o", "--out", metavar="PICTURE.png", help="draw the selection on the scene")
    add_force(p)


def scene_inputs(path: str) -> list:
    """The scene file and every file it names (an -o onto one of them is refused)."""

    p = Path(path)
    out = [p]
    if p.suffix.lower() == ".json" and p.is_file():
        try:
            s = read_scene(p)
            out += [q for q in (s.color_path, s.depth_path, s.labels_path, s.cloud_path) if q is not None]
        except GalError:
            pass  # reported when the scene is loaded
    return out


def _load_scene(path: str, model, model_path: str | None = None):
    from gal_ppl.perception import scene_from_cloud  # noqa: PLC0415  off gal --help's path
    from gal_ppl.perception.recipe import RECIPE_KEY, featurise_like  # noqa: PLC0415  off gal --help's path

    p = Path(path)
    if not p.exists():
        raise DataError("scene file not found", path=p)
    scene = scene_from_cloud(p) if p.suffix.lower() in (".pcd", ".ply") else read_scene(p)
    # as the model's data was featurised (its recorded recipe); a dataset scene's own segmentation
    return featurise_like(scene, model.extractor, model.config.get(RECIPE_KEY), p, model_path)


def run(args) -> int:
    if not args.sentence.strip():
        raise DataError("empty sentence", field="SENTENCE")
    with optional_out(args.out, "picture", args, inputs=[*scene_inputs(args.scene), args.model]):
        return _run(args)


def _run(args) -> int:
    strategy, model = strategy_and_model(args)
    scene = _load_scene(args.scene, model, str(Path(args.model) / "model.json"))
    choice = model.select(args.sentence, scene, strategy, beam=args.beam, presuppose=args.presuppose)
    out = {"sentence": args.sentence, "scene": scene.id, "inference": args.inference}
    if choice is None:
        why = model.parser.parse(args.sentence, beam=args.beam).reason or "nothing could be parsed"
        out.update(selected=[], probability=None, logical_forms=[], note=f"no logical form: {why}")
    else:
        out.update(selected=list(choice.selected), probability=choice.prob, method=choice.method,
                   logical_forms=[{"logical_form": row["logical_form"], "p_z_given_x": row["p_z_given_x"],
                                   "p_z_given_x_O_G": row["p_z_given_selection"]} for row in choice.beam(args.top)],
                   marginals=choice.object_marginals(), skipped=choice.problem.info.get("skipped", []))
        if choice.diagnostics.get("auto_warning"):      # auto never passes an estimate off as converged
            out["converged"], out["warning"] = False, choice.diagnostics["auto_warning"]
        pairs = _relied(choice.problem, choice.prediction, out["selected"])
        if pairs:
            out["relied_pairs"] = [{"relation": r, "x": a, "y": b} for a, b, r in pairs]
    if args.out:
        _draw(scene, out, args.sentence, args.out)
        out["picture"] = args.out
    if args.json:
        print(dumps_json(out, indent=1))
    else:
        sel = ", ".join(out["selected"]) or "(nothing)"
        p = out.get("probability")
        print(f"selected: {sel}" + (f"   P(G|x,O) = {p:.3f}" if p is not None and not math.isnan(p) else ""))
        for lf in out["logical_forms"]:
            print(f"  {lf['p_z_given_x']:.3f}  {lf['logical_form']}   "
                  f"(given the selection: {lf['p_z_given_x_O_G']:.3f})")
        if out.get("relied_pairs"):
            print("relied on: " + pair_text([(d["x"], d["y"], d["relation"]) for d in out["relied_pairs"]]))
        if out.get("note"):
            print(out["note"])
        if out.get("warning"):
            print(out["warning"])
        if args.out:
            print(f"picture: {args.out}")
    return 0


def _relied(prob, pred, selected) -> list[tuple[str, str, str]]:
    """The pair relations ``(x, y, relation)`` a relational selection relied on: in the model's
    own world (each atom as its classifier decides it), the pairs that make a selected ``x``
    satisfy the ``∃y`` part of the most probable form given the selection."""
    import torch  # noqa: PLC0415  off gal --help's path

    if not prob.relations or not selected:
        return []
    score = pred.z if pred is not None and pred.z is not None else prob.log_prior
    z = prob.logical_forms[int(torch.argmax(torch.as_tensor(score).detach()))]
    try:
        with torch.no_grad():
            return relied_pairs(z, prob.object_ids, selected, model_world(prob.detach()))
    except GalError:
        return []


def _draw(scene, out, title, path):
    """The selection on the scene's RGB image (relied-on pairs as arrows), or, for a scene that
    comes as features only, the objects as a table with the selection marked and the relied-on
    pairs listed."""
    selected = out["selected"]
    pairs = [(d["x"], d["y"], d["relation"]) for d in out.get("relied_pairs", [])]
    rgb = scene.info.get("_rgb")
    if rgb is not None and all(o.mask is not None for o in scene.objects):
        masks = {o.id: o.mask for o in scene.objects}
        pic = draw_objects(rgb, masks, highlight=set(selected), title=title)
        save_picture(path, draw_relations(pic, masks, pairs, top=pic.shape[0] - rgb.shape[0]))
        return
    if scene.has_frame or scene.cloud_path is not None or not all(o.features for o in scene.objects):
        raise GalError("this scene has no RGB image and pixel masks to draw on")
    channels = list(dict.fromkeys(k for o in scene.objects for k in o.attributes))
    marg = out.get("marginals")
    probs = None if marg is None else {"o in G": [marg[o.id] for o in scene.objects]}
    header, rows = object_table(scene, channels, probs, marks={o: "*" for o in selected})
    p = out.get("probability")
    known = p is not None and not math.isnan(p)
    head = f"{title}  ->  {{{', '.join(selected)}}}" + (f"  P(G|x,O) = {p:.3f}" if known else "")
    notes = [f"relied on: {pair_text(pairs, limit=200)}"] if pairs else []
    save_picture(path, draw_table(header, rows, highlight=set(selected), title=head, notes=notes))
