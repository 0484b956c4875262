"""How sure is a clear pose? The threshold of ``PoseSettings.clear_confidence``, chosen on data.

    python bench/early_stop.py [--scenes 30] [--first-scene 1000] [--clutter-images 5]
                               [--precision 0.95] [--csv results/early_stop.csv] [--checkpoint PT]
                               [--searches NAME[+FIELD=VALUE],...] [--chain A>B>C] [--clear-confidence C]
                               [--clear-min-inliers N]
                               [--report CSV [CSV ...]]

The pose search runs its cheap search first (``PoseSettings.searches()``) and stops there
when the best pose's confidence reaches ``clear_confidence`` and its inliers
``clear_min_inliers`` (``--clear-min-inliers``: the least the tables count as clear). This
bench runs that first search alone on validation scenes that no other bench uses:
``--scenes`` single-object scenes of each unseen object (7, 8, 20, 26, 29; seeds from
``--first-scene``, after those of bench/single_object.py) and ``--clutter-images`` images of
each scene of the rendered protocol (scene seed 7, not its 2019 or 2020). For each search it
records the best pose's confidence and inliers and whether that pose lies within 10% of the
diameter of an instance of the object (ADD-S), and prints, per threshold, the share of
searches that would stop and how often a stopping pose is right; the least threshold whose
stopping poses are right ``--precision`` of the time or more in both kinds of scene is the one
to ship.

Which searches follow the cheap one, and in what order? ``--searches cheap,cheap-any,cyclic,any``
runs each named search alone on every image (``cheap``: the first search; ``cheap-any``: its
budgets under all six relabellings; ``cyclic``, ``any``: the full budgets under the cyclic and
under all the relabellings, the last two of ``PoseSettings.searches()``) and records each one's
best pose. A chain of them merges by confidence (``estimate_poses``), so its best pose is the
most confident of the searches it ran, and it runs the next only while that one is not clear
(``--clear-confidence``, ``--clear-min-inliers``): each chain's found share and seconds follow
from the rows without running it (the seconds of searches run alone: a chain reuses some of its earlier searches'
refinements, so it takes a little less). A search changed in its settings is written
``NAME+FIELD=VALUE`` (``cyclic+image_refine_top=12``, ``any+image_refine.later_passes_top=12``)
and a chain holding it ``--chain "cheap>cyclic+image_refine_top=12>any"``. ``--report CSV
[CSV ...]`` prints both tables from earlier runs' rows (those of separate runs may be joined,
e.g. runs of different scenes in parallel).

    python bench/early_stop.py --searches cheap,cheap-any,cyclic,any --clutter-images 0 \
        --csv results/search_chain.csv
"""

from __future__ import annotations

import argparse
import warnings
from dataclasses import replace

import numpy as np

from cornet.assets import TLESS_MODELS
from cornet.detector.infer import Detector
from cornet.eval.metrics import add_symmetric
from cornet.io import InputError, read_csv, write_csv
from cornet.mesh import MeshWarning
from cornet.pipeline import Target, run_image
from cornet.pose import PoseSettings, is_clear
from cornet.symmetry import find_symmetries
from cornet.synth.dataset import SceneMaker, SynthJob
from cornet.synth.protocol import SCENE_TARGETS, scene_job, single_object_settings

OBJECTS = (7, 8, 20, 26, 29)
CLUTTER_SEED = 7
THRESHOLDS = np.round(np.arange(0.30, 0.905, 0.025), 3)
# The chains compared by chain_report: today's PoseSettings.searches() first.
CHAINS = {
    "today: cheap, cyclic, any": ("cheap", "cyclic", "any"),
    "cheap, any": ("cheap", "any"),
    "cheap, cheap-any, cyclic, any": ("cheap", "cheap-any", "cyclic", "any"),
    "cheap, cheap-any, any": ("cheap", "cheap-any", "any"),
    "cheap, cyclic": ("cheap", "cyclic"),
    "cheap, cheap-any": ("cheap", "cheap-any"),
}


def named_searches(settings: PoseSettings) -> dict[str, PoseSettings]:
    """The searches a chain may hold, each to be run alone: ``PoseSettings.searches()``'s
    (the cheap one, then for a cyclic detector the full cyclic and the full mirrored one) and
    the cheap one under all six relabellings."""
    chain = [replace(s, max_results=settings.max_results) for s in settings.searches()]
    named = {"cheap": chain[0], "cheap-any": replace(chain[0], label_orders="any")}
    if len(chain) == 3:
        named.update(cyclic=chain[1], any=chain[2])
    return named


def search_of(spec: str, named: dict[str, PoseSettings]) -> PoseSettings:
    """The search a ``--searches`` entry names: a name of ``named``, then any number of
    ``+FIELD=VALUE`` of PoseSettings or ``+image_refine.FIELD=VALUE`` (e.g.
    ``cyclic+image_refine_top=12``: the full cyclic search refining 12 poses against the image)."""
    name, *overrides = spec.split("+")
    if name not in named:
        raise SystemExit(f"--searches: {name} is not among this detector's {', '.join(named)}")
    search = named[name]
    for override in overrides:
        field_name, _, value = override.partition("=")
        owner, _, inner = field_name.partition(".")
        holder = getattr(search, owner) if inner else search
        key = inner or owner
        current = getattr(holder, key, "")
        if not value or not isinstance(current, int | float | None):
            raise SystemExit(f"--searches {spec}: {override!r} is not FIELD=NUMBER of a numeric setting")
        number = float(value) if isinstance(current, float) or "." in value else int(value)
        changed = replace(holder, **{key: number})
        search = replace(search, **{owner: changed}) if inner else changed
    return search


def _error(pose, instances, points, symmetries, diameter: float) -> float:
    """The least ADD-S (× diameter) of ``pose`` to any of the object's ``instances`` (poses)."""
    return min(add_symmetric(pose.R, pose.t, t.R, t.t, points, symmetries) / diameter for t in instances)


def _scenes(args):
    """(kind, scene label, SceneMaker, scene id, image id, target ids) of every validation image."""
    for obj_id in OBJECTS:
        for seed in range(args.first_scene, args.first_scene + args.scenes):
            job = SynthJob(single_object_settings(obj_id), images=1, seed=seed)
            yield "single", f"obj {obj_id} seed {seed}", job, 0, 0, (obj_id,)
    for scene_id, targets in SCENE_TARGETS.items() if args.clutter_images else ():
        job = scene_job(scene_id, args.clutter_images, CLUTTER_SEED)
        for im_id in range(args.clutter_images):
            yield "clutter", f"scene {scene_id} image {im_id}", job, scene_id, im_id, targets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=30, help="single-object scenes per object (default: 30)")
    parser.add_argument("--first-scene", type=int, default=1000, help="seed of the first one (default: 1000)")
    parser.add_argument("--clutter-images", type=int, default=5, help="images per protocol scene (default: 5)")
    parser.add_argument("--precision", type=float, default=0.95, help="share of stopping poses right (default: 0.95)")
    parser.add_argument("--csv", default="results/early_stop.csv", help="one row per search (default: %(default)s)")
    parser.add_argument("--checkpoint", help="detector checkpoint (default: the shipped one)")
    parser.add_argument("--searches", default="cheap", help="searches run alone, comma-separated: cheap, cheap-any, "
                        "cyclic, any, each with +FIELD=VALUE changes (default: cheap)")  # fmt: skip
    parser.add_argument("--chain", action="append", default=[], metavar="A>B>C",
                        help="a chain of --searches entries to report beside today's (repeatable)")  # fmt: skip
    parser.add_argument("--clear-confidence", type=float, help="the chains' threshold (default: the search's)")
    parser.add_argument("--clear-min-inliers", type=int, help="a clear pose's least inliers (default: the search's)")
    parser.add_argument("--report", nargs="+", metavar="CSV", help="the tables of earlier runs' rows; runs nothing")
    args = parser.parse_args()
    clear = PoseSettings()
    if args.clear_confidence is not None:
        clear = replace(clear, clear_confidence=args.clear_confidence)
    if args.clear_min_inliers is not None:
        clear = replace(clear, clear_min_inliers=args.clear_min_inliers)
    if args.report:
        rows = [row for path in args.report for row in read_rows(path)]
        report(rows, args.precision, clear.clear_min_inliers)
        chain_report(rows, clear, args.chain)
        return
    warnings.simplefilter("ignore", MeshWarning)
    detector = Detector(args.checkpoint)
    settings = PoseSettings.for_detector(detector)
    named = named_searches(settings)
    names = args.searches.split(",")
    available = {spec: search_of(spec, named) for spec in names}
    first = named["cheap"]
    if "cheap" in names:
        print(f"the first search: {first.max_refined} clusters refined, {first.max_scored} scored, "
              f"{first.image_refine_top} refined against the image, {first.label_orders} orders")  # fmt: skip
    rows = []
    symmetries: dict[int, tuple] = {}
    job_made, maker = None, None
    for kind, label, job, scene_id, im_id, targets in _scenes(args):
        if job is not job_made:  # a protocol scene's images share one job
            job_made, maker = job, SceneMaker(job, TLESS_MODELS)
        scene = maker.make(scene_id, im_id)
        targets_here = [Target(o, maker.models[o], maker.corners[o]) for o in targets]
        detections = detector.detect(scene.rgb)
        for name in names:
            result = run_image(scene.rgb, scene.spec.camera, targets_here, detections=detections,
                               settings=available[name])  # fmt: skip
            for target in targets_here:
                model = target.model
                if target.obj_id not in symmetries:
                    symmetries[target.obj_id] = (model.sample_points(1000, seed=0), find_symmetries(model).discrete)
                points, discrete = symmetries[target.obj_id]
                instances = [o.pose for o in scene.spec.objects if o.obj_id == target.obj_id]
                poses = result.poses[target.obj_id]
                best = poses[0] if poses else None
                error = _error(best.pose, instances, points, discrete, model.diameter) if best else float("inf")
                rows.append({
                    "kind": kind, "scene": label, "obj_id": target.obj_id, "search": name,
                    "instances": len(instances),
                    "confidence": round(best.confidence, 5) if best else 0.0,
                    "score": round(best.score, 5) if best else 0.0,
                    "separation": round(best.separation, 5) if best else 0.0,
                    "inliers": best.inliers if best else 0,
                    "error": round(error, 5), "right": error < 0.1,
                    "seconds": round(result.pose_seconds[target.obj_id], 3),
                })  # fmt: skip
        here = rows[-len(targets_here) * len(names):]
        print(f"{len(rows):4d} searches; {label}: " + ", ".join(
            f"obj {r['obj_id']} {r['search']} conf {r['confidence']:.3f} {'right' if r['right'] else 'wrong'}"
            for r in here
        ), flush=True)  # fmt: skip
    out = write_csv(args.csv, rows)
    report(rows, args.precision, clear.clear_min_inliers)
    chain_report(rows, clear, args.chain)
    print(f"-> {out}")


def read_rows(path: str) -> list[dict]:
    """The rows of a CSV this bench wrote, with their numbers and flags parsed (a CSV of an
    earlier version, without a search column, holds the first search's rows)."""
    needed = {"kind", "scene", "obj_id", "confidence", "inliers", "right", "seconds"}
    try:
        rows = read_csv(path, needed, "rows of bench/early_stop.py")
    except InputError as error:
        raise SystemExit(f"error: {error}") from None
    for row in rows:
        row.setdefault("search", "cheap")
        row["confidence"], row["seconds"] = float(row["confidence"]), float(row["seconds"])
        row["inliers"] = int(row["inliers"])
        row["right"] = row["right"] == "True"
    return rows


def report(rows: list[dict], precision: float, min_inliers: int = 0) -> float | None:
    """Prints stop share and precision per threshold of the confidence (poses of at least
    ``min_inliers`` inliers) for each kind of scene; returns the least threshold whose stopping
    poses are right ``precision`` of the time or more in every kind."""
    rows = [r for r in rows if r.get("search", "cheap") == "cheap"]
    if not rows:
        return None
    kinds = sorted({r["kind"] for r in rows})
    print(f"stopping: confidence at least the threshold and {min_inliers} inliers or more")
    print(f"{'threshold':>9} " + " ".join(f"{k + ' stop':>13} {k + ' right':>13}" for k in kinds))
    holds = []
    for threshold in THRESHOLDS:
        cells, held = [], True
        for kind in kinds:
            of_kind = [r for r in rows if r["kind"] == kind]
            stopping = [r for r in of_kind if r["confidence"] >= threshold and r["inliers"] >= min_inliers]
            right = sum(r["right"] for r in stopping) / len(stopping) if stopping else float("nan")
            held &= not stopping or right >= precision
            cells.append(f"{len(stopping) / len(of_kind):>13.0%} {right:>13.1%}")
        print(f"{threshold:>9.3f} " + " ".join(cells))
        holds.append(held)
    # The least threshold from which on every higher one holds too: precision is not monotone.
    chosen = None
    for threshold, held in zip(THRESHOLDS[::-1], holds[::-1], strict=True):
        if not held:
            break
        chosen = float(threshold)
    found = {k: np.mean([r["right"] for r in rows if r["kind"] == k]) for k in kinds}
    print("the first search's best pose right: " + ", ".join(f"{k} {v:.1%}" for k, v in found.items()))
    print(f"least threshold right {precision:.0%} of the time in every kind: {chosen}")
    return chosen


def chain_outcome(
    searches: dict[str, dict], chain: tuple[str, ...], clear: PoseSettings
) -> tuple[bool, float, int]:
    """Whether the chain's best pose is right, its seconds and how many searches it ran, from
    each search's row of one target in one image: the searches run in turn while the most
    confident pose so far is not clear (``is_clear`` by ``clear``'s thresholds), and the most
    confident one is the answer."""
    confidence, inliers, right, seconds = -1.0, 0, False, 0.0
    for count, name in enumerate(chain, 1):
        row = searches[name]
        seconds += row["seconds"]
        if row["confidence"] > confidence:
            confidence, inliers, right = row["confidence"], row["inliers"], row["right"]
        if is_clear(confidence, inliers, clear):
            return right, seconds, count
    return right, seconds, len(chain)


def chain_report(rows: list[dict], clear: PoseSettings, extra: list[str] = ()) -> None:
    """Found share and seconds of every chain in CHAINS and ``extra`` ("A>B>C") whose searches
    the rows hold, per kind."""
    groups: dict[tuple, dict[str, dict]] = {}
    for r in rows:
        groups.setdefault((r["kind"], r["scene"], r["obj_id"]), {})[r.get("search", "cheap")] = r
    names = set.intersection(*(set(g) for g in groups.values())) if groups else set()
    for label in extra:
        if missing := [name for name in label.split(">") if name not in names]:
            print(f"--chain {label}: every image's rows lack {', '.join(missing)} (run it with --searches)")
    chains = CHAINS | {label.replace(">", ", "): tuple(label.split(">")) for label in extra}
    chains = {label: chain for label, chain in chains.items() if set(chain) <= names}
    if len(chains) < 1 or names == {"cheap"}:
        return
    print(f"chains of searches, each next one run while the best pose is not clear (confidence below "
          f"{clear.clear_confidence} or fewer than {clear.clear_min_inliers} inliers):")  # fmt: skip
    width = max(len(label) for label in chains)
    print(f"{'chain':<{width}} {'kind':<8} {'found':>6} {'s median':>8} {'s p90':>6} {'s mean':>6} {'searches':>8}")
    for label, chain in chains.items():
        for kind in sorted({k for k, _, _ in groups}):
            outcomes = [chain_outcome(g, chain, clear) for (k, _, _), g in groups.items() if k == kind]
            right, seconds, count = (np.array(v, float) for v in zip(*outcomes, strict=True))
            print(f"{label:<{width}} {kind:<8} {right.mean():>6.1%} {np.median(seconds):>8.2f} "
                  f"{np.percentile(seconds, 90):>6.2f} {seconds.mean():>6.2f} {count.mean():>8.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
