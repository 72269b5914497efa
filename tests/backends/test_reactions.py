"""Reactions: touching materials turn into others, at the rate the table asks, and every
backend equals the reference bit for bit."""

import numpy as np
import pytest
from lockstep import step_beside_the_reference

from grainfall import Simulation, materials, scenes
from grainfall.core import REACTION_EDGES
from grainfall.materials import Kind, Material, Reaction

#: Two solids that never move, so that a pair of them stays touching until it reacts.
RED = Material("red", Kind.SOLID, 1.0, (200, 40, 40, 255))
BLUE = Material("blue", Kind.SOLID, 1.0, (40, 40, 200, 255))
DONE = Material("done", Kind.SOLID, 1.0, (40, 200, 40, 255))
#: The backends whose settled bricks sleep (the others step every block).
SLEEPING = {"cpu", "wgpu"}


def volcano_table(momentum: bool = False) -> materials.MaterialTable:
    """The volcano's materials and reactions, a catalyst among them, and one more reaction
    of a probability below one that makes a solid."""
    table = scenes.builtin("volcano").materials.with_material(RED)
    table = table.with_reactions(Reaction(("steam", "red"), ("water", "red"), probability=0.3))
    return table.with_momentum() if momentum else table


@pytest.mark.parametrize("momentum", [False, True], ids=["plain", "momentum"])
@pytest.mark.parametrize("seed", [0, 7])
def test_a_random_mix_that_reacts_equals_the_reference_bit_for_bit(backend, momentum, seed):
    table = volcano_table(momentum)
    cells = scenes.random_fill((12, 10, 14), table, seed=seed)
    start = Simulation(cells, table, backend="reference").counts()
    reference = step_beside_the_reference(cells, table, backend, seed, aux=momentum)
    counts = reference.counts()
    assert counts["stone"] > start["stone"] and counts["lava"] < start["lava"]
    assert sum(counts.values()) == sum(start.values())
    tags = [np.bincount((c >> 3).ravel(), minlength=32) for c in (cells, reference.cells)]
    assert np.array_equal(*tags), "a cell that reacts keeps its tags"


def pairs_grid(n: int) -> np.ndarray:
    """``n`` by ``n`` pairs of a red cell beside a blue one along x, each alone in a 4 x 4 x 4
    cube of void (so each pair touches only itself); ids of :func:`pairs_table`."""
    cells = np.zeros((4, 4 * n, 4 * n), np.uint8)
    cells[1, 1::4, 1::4] = 2
    cells[1, 1::4, 2::4] = 3
    return cells


def pairs_table(probability: float) -> materials.MaterialTable:
    return materials.MaterialTable(
        (materials.VOID, materials.SOLID, RED, BLUE, DONE),
        reactions=(Reaction(("red", "blue"), ("done", "done"), probability),),
    )


@pytest.mark.parametrize("probability", [1.0, 0.25])
def test_a_touching_pair_reacts_with_the_probability_over_24_per_step(probability):
    steps, n = 24, 40
    sim = Simulation(pairs_grid(n), pairs_table(probability), backend="cpu")
    sim.step(steps)
    counts = sim.counts()
    assert counts["done"] % 2 == 0 and counts["red"] == counts["blue"]  # the pair as one
    reacted = counts["done"] / 2 / n**2
    rate = probability / (2 * len(REACTION_EDGES))
    expected = 1 - (1 - rate) ** steps
    spread = 4 * (expected * (1 - expected) / n**2) ** 0.5  # four standard deviations
    assert abs(reacted - expected) < spread, (reacted, expected)


def test_reactions_keep_a_settled_grid_awake_until_nothing_can_react(backend):
    """Sparse stepping lets a brick sleep only where no pair can react: a grid of still solids
    keeps reacting until every pair has, and then sleeps."""
    cells = pairs_grid(4)
    sims = [
        Simulation(cells, pairs_table(0.1), backend=b, sparse=True) for b in ("reference", backend)
    ]
    for _ in range(30):
        for sim in sims:
            sim.step(32)
        assert np.array_equal(sims[1].cells, sims[0].cells), sims[1].t
    assert sims[1].counts()["done"] == 32, "every pair reacted"
    if backend in SLEEPING:
        assert sims[1].awake_fraction == 0.0


def test_a_table_without_reactions_leaves_the_same_grid_unchanged():
    cells = pairs_grid(4)
    sim = Simulation(cells, pairs_table(1.0).without_reactions(), backend="cpu")
    sim.step(200)
    assert np.array_equal(sim.cells, cells)
