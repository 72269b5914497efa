"""What reactions cost: steps per second of the built-in volcano with its reactions against the
same scene without them, on each backend present.

Each pair runs from step 0 for the same steps, alternately (without, with, without, with), on
an otherwise idle machine; a ratio of the medians below 1 is what reactions cost. The cells
differ between the two (without reactions lava never turns to stone, nor water to steam), so
this measures what a user gets by turning them on, not the same cells stepped two ways.
Reactions add no memory per cell (a table of 64 words).

    python benchmarks/reactions.py                          # 64 and 128, steps 0-400
    python benchmarks/reactions.py --sizes 64 --steps 200 --repeat 1 --backends cpu
"""

from __future__ import annotations

import argparse
import dataclasses

from grainfall import backends, scenes
from grainfall.scenes import Scene
from momentum import without_and_with  # benchmarks/momentum.py: the same pairs of runs


def volcano(n: int):
    """The volcano at size ``n``, with its reactions or without."""

    def scene(on: bool) -> Scene:
        scene = scenes.builtin("volcano", n)
        if on:
            return scene
        return dataclasses.replace(scene, materials=scene.materials.without_reactions())

    return scene


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 128])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--repeat", type=int, default=2, help="runs of each (median)")
    parser.add_argument("--backends", nargs="+", default=None)
    args = parser.parse_args()
    names = args.backends or list(backends.available())
    names = [b for b in names if b != "reference"]  # the specification: far too slow here
    print("backend size  without (steps/s)  with (steps/s)  with / without")
    for backend in names:
        for n in args.sizes:
            plain, reacting = without_and_with(volcano(n), args.steps, backend, args.repeat)
            print(f"{backend:7} {n:4} {plain:18.1f} {reacting:15.1f} {reacting / plain:15.2f}")


if __name__ == "__main__":
    main()
