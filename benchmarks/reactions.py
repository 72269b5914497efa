"""What reactions and cohesion cost: steps per second of the built-in volcano with its
reactions, and of the sandcastle with its reactions and cohesion, against the same scenes
without them, on each backend present.

Each pair runs from step 0 for the same steps, alternately (without, with, without, with), on
an otherwise idle machine; a ratio of the medians below 1 is what they cost. The cells differ
between the two (without reactions lava never turns to stone, nor water to steam; without
cohesion the castle slumps at once), so this measures what a user gets by turning them on,
not the same cells stepped two ways. Neither adds memory per cell (reactions: a table of 64
words).

    python benchmarks/reactions.py                          # 64 and 128, steps 0-400
    python benchmarks/reactions.py --sizes 64 --steps 200 --repeat 1 --backends cpu
"""

from __future__ import annotations

import dataclasses

from grainfall import scenes
from grainfall.scenes import Scene
from momentum import compare  # benchmarks/momentum.py: the same pairs of runs, the same table


def built_in(name: str, n: int):
    """Built-in ``name`` at size ``n``, as it is or without its reactions and cohesion."""

    def scene(on: bool) -> Scene:
        scene = scenes.builtin(name, n)
        if on:
            return scene
        plain = tuple(dataclasses.replace(m, cohesion=0) for m in scene.materials)
        table = dataclasses.replace(scene.materials, materials=plain, reactions=())
        return dataclasses.replace(scene, materials=table)

    return scene


def main() -> None:
    compare(__doc__.splitlines()[0], ("volcano", "sandcastle"), built_in, [64, 128], 400)


if __name__ == "__main__":
    main()
