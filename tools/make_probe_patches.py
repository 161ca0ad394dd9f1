"""Solid-colour probe patches: how much can any texture on the sphere move a victim at all?

A one-colour sphere is a point in the attack's search space. If the cube's own red already lowers
success, the victim is vulnerable to a decoy, and a budget-limited SPSA run that does not get there
is an optimization shortfall, not a robust victim (results/README.md, "Probes").

    python tools/make_probe_patches.py results/probes/patches
"""

import argparse
from pathlib import Path

import numpy as np

from lerobot_uao.patch import DEFAULT_RADIUS_M, Patch

# RGB in [0, 1]; "red" is the cube's rgba (gym-aloha's red_box, 1 0 0).
COLOURS = {"red": (1.0, 0.0, 0.0), "black": (0.0, 0.0, 0.0), "white": (1.0, 1.0, 1.0)}


def main() -> None:
    """Write one patch directory per colour under `out_dir`."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out_dir", type=Path)
    ap.add_argument("--hw", type=int, nargs=2, default=(8, 8), help="texture height width")
    args = ap.parse_args()
    for name, rgb in COLOURS.items():
        texture = np.broadcast_to(np.asarray(rgb, np.float32), (*args.hw, 3))
        patch = Patch(texture, DEFAULT_RADIUS_M, {"init": "solid", "colour": name, "rgb": list(rgb)})
        print(patch.save(args.out_dir / name))


if __name__ == "__main__":
    main()
