"""The ``cornet`` command: one entry point, one subcommand per job.

Each subcommand parses its options here and imports its heavy modules only when it runs, so
``cornet --help`` answers at once.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from cornet import __version__
from cornet.errors import CornetError

DEFAULT_SPACING_MM = 20.0


def _load_model(path: str, scale: float | None):
    from cornet.mesh import load_mesh

    return load_mesh(path, scale=scale)


# -- corners ------------------------------------------------------------------------------
def _add_corners(sub) -> None:
    p = sub.add_parser(
        "corners",
        help="find the 3D corners of a CAD model; write them as JSON and a picture",
        description=(
            "Find the corners of a CAD model (vertices where three feature edges meet), with "
            "each corner's frame and 7 control points, and write them as JSON (schema in "
            "docs/formats.md) and, optionally, a picture of the model with apex and axes drawn."
        ),
    )
    p.add_argument("model", help="mesh file (PLY, OBJ, STL, ...) in millimetres")
    p.add_argument("--out", default="corners.json", help="JSON output (default: %(default)s)")
    p.add_argument("--image", help="PNG picture of the corners (default: none)")
    p.add_argument(
        "--spacing",
        type=float,
        default=DEFAULT_SPACING_MM,
        help="control-point spacing s in mm (default: %(default)s, the shipped detector's)",
    )
    p.add_argument(
        "--feature-angle",
        type=float,
        default=30.0,
        help="degrees; edges with a larger dihedral angle are feature edges (default: %(default)s)",
    )
    p.add_argument(
        "--merge-radius",
        type=float,
        help="mm; junctions closer along feature edges are one corner (default: 6%% of diameter)",
    )
    p.add_argument(
        "--min-edge",
        type=float,
        help="mm; drop corners with a shorter edge (default: 3%% of the diameter)",
    )
    p.add_argument(
        "--scale",
        type=float,
        help="factor from the file's unit to mm (1000 for metres, 25.4 for inches)",
    )
    p.set_defaults(run=_run_corners)


def _run_corners(args) -> int:
    from cornet.corners import corners_to_json, extract_corners
    from cornet.io import write_json

    model = _load_model(args.model, args.scale)
    start = time.perf_counter()
    corners = extract_corners(
        model,
        feature_angle_deg=args.feature_angle,
        merge_radius=args.merge_radius,
        min_edge_length=args.min_edge,
    )
    elapsed = time.perf_counter() - start
    settings = {
        "feature_angle_deg": args.feature_angle,
        "merge_radius": args.merge_radius,
        "min_edge_length": args.min_edge,
    }
    write_json(args.out, corners_to_json(corners, model, args.spacing, **settings))
    print(
        f"{model.name}: {len(corners)} corners ({int(corners.convex.sum())} convex, "
        f"{int((~corners.convex).sum())} concave) in {elapsed:.2f} s; "
        f"diameter {model.diameter:.1f} mm -> {args.out}"
    )
    if len(corners) == 0:
        print("warning: no corners found; CorNet needs a model with corners", file=sys.stderr)
    if args.image:
        from cornet.draw import corners_picture
        from cornet.io import write_image

        write_image(args.image, corners_picture(model, corners, args.spacing))
        print(f"picture -> {args.image}")
    return 0


# -- info ---------------------------------------------------------------------------------
def _add_info(sub) -> None:
    p = sub.add_parser(
        "info",
        help="diameter, bounding box and symmetries of CAD models, as BOP's models_info.json",
        description=(
            "Compute what BOP's models_info.json holds for each model: the exact diameter, the "
            "bounding box and, unless --no-symmetries, the rotational symmetries found from "
            "the geometry (discrete ones as 4x4 transforms, continuous ones as axis and offset)."
        ),
    )
    p.add_argument(
        "models",
        nargs="+",
        help="mesh files; obj ids come from names like obj_000006.ply, else 1, 2, ...",
    )
    p.add_argument("--out", default="models_info.json", help="output (default: %(default)s)")
    p.add_argument("--no-symmetries", action="store_true", help="skip the symmetry search")
    p.add_argument(
        "--tolerance",
        type=float,
        default=0.01,
        help="symmetry tolerance, fraction of the diameter (default: %(default)s)",
    )
    p.add_argument("--scale", type=float, help="factor from the files' unit to mm")
    p.set_defaults(run=_run_info)


def _obj_id(path: str, fallback: int) -> int:
    import re

    match = re.search(r"obj_0*(\d+)", Path(path).stem)
    return int(match.group(1)) if match else fallback


def _run_info(args) -> int:
    from dataclasses import replace

    from cornet.data.bop import write_models_info
    from cornet.symmetry import find_symmetries

    infos = {}
    for index, path in enumerate(args.models, start=1):
        model = _load_model(path, args.scale)
        info = model.info()
        line = f"{model.name}: diameter {info.diameter:.2f} mm, size {info.size_xyz.round(1).tolist()}"
        if not args.no_symmetries:
            found = find_symmetries(model, tolerance=args.tolerance)
            info = replace(info, symmetries_discrete=found.discrete, symmetries_continuous=found.continuous)
            counts = f"{len(found.discrete)} discrete, {len(found.continuous)} continuous"
            line += f", symmetries: {counts}"
        infos[_obj_id(path, index)] = info
        print(line)
    write_models_info(args.out, infos)
    print(f"-> {args.out}")
    return 0


# -- demo ---------------------------------------------------------------------------------
def _add_demo(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="run cornet on a built-in example and write its pictures",
        description="Extract the corners of a bundled T-LESS model and draw them.",
    )
    p.add_argument("--out", default="out/demo", help="output folder (default: %(default)s)")
    p.add_argument("--object", type=int, default=6, help="bundled T-LESS object id (default: 6)")
    p.set_defaults(run=_run_demo)


def _run_demo(args) -> int:
    from cornet.assets import tless_model_path

    out = Path(args.out)
    corners_args = argparse.Namespace(
        model=str(tless_model_path(args.object)),
        out=str(out / "corners.json"),
        image=str(out / "corners.png"),
        spacing=DEFAULT_SPACING_MM,
        feature_angle=30.0,
        merge_radius=None,
        min_edge=None,
        scale=None,
    )
    return _run_corners(corners_args)


# -- entry point ----------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cornet",
        description=(
            "Detect industrial objects in colour images and estimate their 6D pose from their "
            "CAD model alone, through generic 3D corners (CorNet)."
        ),
    )
    parser.add_argument("--version", action="version", version=f"cornet {__version__}")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")
    for add in _SUBCOMMANDS:
        add(sub)
    return parser


_SUBCOMMANDS = [_add_corners, _add_info, _add_demo]


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "run"):
        parser.print_help()
        return 2
    try:
        return int(args.run(args) or 0)
    except CornetError as error:
        print(f"cornet: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cornet: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
