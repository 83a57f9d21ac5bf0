"""How often the route returns a mirrored map from a seed that was not mirrored, from maps saved by
`benchmarks/stress_sets.py --save-maps DIR` (any version of the code): each pair's final map and the network's map
alone (its seed) scored by the orientation score (`ud2e.mesh.map_orientation`, on geodesic patches of the
source) onto the target; a flip: final below 0 where the seed scored 0 or more.

    .venv/bin/python benchmarks/route_flips.py DIR [DIR ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ud2e.mesh.map_orientation import orientation_score


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+")
    args = parser.parse_args()
    print("| maps | pairs | seed mirrored (< 0) | final mirrored | flips (seed >= 0, final < 0) |\n|---|---|---|---|---|")
    for folder in args.folders:
        seeds, finals = [], []
        for path in sorted(Path(folder).glob("*.npz")):
            d = np.load(path)
            mesh = (d["source_verts"], d["source_faces"], d["target_verts"], d["target_faces"])
            seeds.append(orientation_score(*mesh, d["network"]))
            finals.append(orientation_score(*mesh, d["final"]))
        seeds, finals = np.array(seeds), np.array(finals)
        print(f"| {folder} | {len(seeds)} | {int((seeds < 0).sum())} | {int((finals < 0).sum())} | "
              f"{int(((seeds >= 0) & (finals < 0)).sum())} |")


if __name__ == "__main__":
    main()
