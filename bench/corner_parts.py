"""The reference parts (cornet.parts) through the corner extractor: a table and a gallery.

    python bench/corner_parts.py [--image docs/images/corner_parts.png]

For each part: the corners a person counts, the corners found, how many pair up within 1% of
the diameter, the worst apex error, and the time. Then the time for a 100k-triangle mesh (the
pocket block subdivided). The gallery draws each part with its corners.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import trimesh

from cornet.corners import find_corners
from cornet.mesh import CadModel
from cornet.parts import PARTS, match_corners


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--image", help="write the gallery here (PNG)")
    args = parser.parse_args()

    print("| part | triangles | expected | found | within 1% | worst apex error (% of diameter) | s |")
    print("|---|---|---|---|---|---|---|")
    tiles = []
    for name, make in PARTS.items():
        part = make()
        start = time.perf_counter()
        corners = find_corners(part.model).corners
        seconds = time.perf_counter() - start
        pairs, distance = match_corners(part.apex, corners.apex, 0.01 * part.model.diameter)
        worst = f"{100 * distance.max() / part.model.diameter:.3f}" if len(distance) else "-"
        print(
            f"| {name} | {len(part.model.faces)} | {len(part.apex)} | {len(corners)} | {len(pairs)} | {worst} |"
            f" {seconds:.2f} |"
        )
        if args.image:
            from cornet.draw import corners_picture

            tiles.append(corners_picture(part.model, corners, 0.12 * part.model.diameter, (420, 315), ((1, -1.3, 1),)))

    part = PARTS["pocket_block"]()
    vertices, faces = trimesh.remesh.subdivide_to_size(part.model.vertices, part.model.faces, max_edge=0.9)
    big = CadModel(vertices, faces, name="pocket_block_100k")
    start = time.perf_counter()
    corners = find_corners(big).corners
    print(f"\n{len(big.faces)} triangles: {len(corners)} corners in {time.perf_counter() - start:.2f} s")

    if args.image:
        from cornet.io import write_image

        columns = 4
        blank = np.full_like(tiles[0], 255)
        tiles += [blank] * (-len(tiles) % columns)
        rows = [np.concatenate(tiles[i : i + columns], axis=1) for i in range(0, len(tiles), columns)]
        write_image(args.image, np.concatenate(rows, axis=0))
        print(f"gallery -> {args.image}")


if __name__ == "__main__":
    main()
