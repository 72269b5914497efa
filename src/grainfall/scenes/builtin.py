"""The built-in scenes. Each is a function of a size ``n`` returning a :class:`Scene`."""

from __future__ import annotations

from collections.abc import Callable

from .. import materials as mats
from .scene import Flow, Scene
from .shapes import Bowl, Box, Cone, Cylinder, Mix, SceneError, Sphere

# The paper's bowl as fractions of n: outer radius, thickness and rim height, chosen so the
# bowl has exactly the paper's 863 solid cells at n = 35.
BOWL_RADIUS, BOWL_THICKNESS, BOWL_RIM = 0.24, 0.072, 0.45


def bowl(n: int = 128) -> Scene:
    """The paper's benchmark: an n x n x n/2 block of sand above a floating solid bowl."""
    c = n / 2
    return Scene(
        (n, n, n),
        shapes=[
            Box("sand", lo=(0, 0, n - n // 2), hi=(n, n, n)),
            Bowl(
                "solid",
                center=(c, c, BOWL_RIM * n),
                radius=BOWL_RADIUS * n,
                thickness=BOWL_THICKNESS * n,
            ),
        ],
        name="bowl",
    )


def hourglass(n: int = 64) -> Scene:
    """Two conical chambers in a solid block, joined by an orifice; sand in the upper one."""
    c, half = n / 2, n / 2
    orifice = max(1.0, n / 24)
    return Scene(
        (n, n, n),
        shapes=[
            Box("solid", lo=(0, 0, 0), hi=(n, n, n)),
            Cone("void", base=(c, c, n - 1), radius=0.45 * n, height=-(half - 1)),
            Cone("void", base=(c, c, 1), radius=0.45 * n, height=half - 1),
            Cylinder("void", base=(c, c, half - 2), radius=orifice, height=4),
            Box("sand", lo=(0, 0, half + 1), hi=(n, n, n - 0.15 * n), only="void"),
        ],
        name="hourglass",
    )


def pile(n: int = 64) -> Scene:
    """Sand poured from a spout onto the floor, where it builds a heap."""
    c = n / 2
    spout = Sphere("sand", center=(c, c, n - 2), radius=max(1.0, n / 32))
    return Scene((n, n, n), emitters=[Flow(spout, "sand")], name="pile")


def dam_break(n: int = 64) -> Scene:
    """A water column against one wall of a tank, released at step 0."""
    return Scene(
        (n, n // 2, n // 2),
        shapes=[Box("water", lo=(0, 0, 0), hi=(n / 4, n // 2, 0.8 * (n // 2)))],
        name="dam-break",
    )


def layers(n: int = 48) -> Scene:
    """Sand, water, oil and gas mixed at random, sorting themselves by density."""
    table = mats.default().with_material(mats.OIL)
    mix = Mix(
        "sand",
        lo=(0, 0, 0),
        hi=(n, n, 0.75 * n),
        materials=("sand", "water", "oil", "gas", "void"),
        weights=(0.2, 0.25, 0.2, 0.15, 0.2),
        seed=1,
    )
    return Scene((n, n, n), materials=table, shapes=[mix], name="layers")


def volcano(n: int = 64) -> Scene:
    """Lava pouring from a volcano into a lake, quenching to stone and boiling water to steam.

    The lava crusts over slowly in the air; the stone heaps at the cone's foot under water and
    the steam gathers under the lid (reactions ``QUENCH`` and ``CRUST``)."""
    table = mats.MaterialTable(
        (mats.VOID, mats.SOLID, mats.WATER, mats.STEAM, mats.LAVA, mats.STONE),
        reactions=(mats.QUENCH, mats.CRUST),
    )
    c, nz = n / 2, n // 2
    top = 0.75 * nz
    return Scene(
        (n, n, nz),
        materials=table,
        shapes=[
            Box("water", lo=(0, 0, 0), hi=(n, n, 0.3 * nz)),
            Cone("solid", base=(c, c, 0), radius=0.3 * n, height=top),
            Cylinder("void", base=(c, c, top - 3), radius=max(1.0, n / 24), height=4),
        ],
        emitters=[Flow(Sphere("lava", center=(c, c, top), radius=max(1.0, n / 32)), "lava")],
        name="volcano",
    )


def kettle(n: int = 64) -> Scene:
    """A pot of water on a hot plate beside a block of ice, under a cold lid.

    The plate (held at 200 degrees) warms the water over it until it boils; the steam rises,
    gives its heat to the water it passes or to the lid (held at 0 degrees), and condenses
    to water that falls back; the water melts the ice (heat, phase changes ``MELTING`` and
    ``BOILING``)."""
    table = mats.MaterialTable(
        (mats.VOID, mats.SOLID, mats.THERMAL_WATER, mats.THERMAL_STEAM, mats.ICE,
         mats.HOT_PLATE, mats.COLD_PLATE),
        phase_changes=(mats.MELTING, mats.BOILING),
    )  # fmt: skip
    ny, nz = n // 2, n // 2
    floor = max(1, n // 32)
    return Scene(
        (n, ny, nz),
        materials=table,
        shapes=[
            Box("hot plate", lo=(0, 0, 0), hi=(0.45 * n, ny, floor)),
            Box("solid", lo=(0.45 * n, 0, 0), hi=(n, ny, floor)),
            Box("water", lo=(0, 0, floor), hi=(n, ny, 0.4 * nz)),
            Box("ice", lo=(0.65 * n, 0.25 * ny, floor), hi=(0.9 * n, 0.75 * ny, 0.65 * nz)),
            Box("cold plate", lo=(0, 0, nz - floor), hi=(n, ny, nz)),
        ],
        name="kettle",
    )


def sandcastle(n: int = 64) -> Scene:
    """A castle of wet sand by the sea, standing as no dry sand could, drying and crumbling.

    Its towers and walls stand in faces of wet sand (cohesion); the sea wets the sand it
    touches, and the castle dries from its surface in the air and slowly crumbles to dry
    sand's angle (reactions ``WETTING`` and ``DRYING``)."""
    if n < 10:  # the beach and its sea take 4 layers of the n / 2
        raise SceneError(f"sandcastle: size must be at least 10 (a castle over its beach), got {n}")
    table = mats.MaterialTable(
        (mats.VOID, mats.SOLID, mats.WATER, mats.SAND, mats.WET_SAND),
        reactions=(mats.WETTING, mats.DRYING),
    )
    ny, nz = n // 2, n // 2
    floor = max(4, n // 16)
    cx, cy = 0.62 * n, ny / 2
    half = n / 8  # the towers stand at the corners of a square of side 2 half
    tower = max(1.0, n / 20)
    corners = [(cx + sx * half, cy + sy * half) for sx in (-1, 1) for sy in (-1, 1)]
    top = floor + n / 8  # of the walls, 2 cells thick between the towers
    walls = [
        Box("wet sand", lo=(cx - half, y - 1, floor), hi=(cx + half, y + 1, top))
        for y in (cy - half, cy + half)
    ] + [
        Box("wet sand", lo=(x - 1, cy - half, floor), hi=(x + 1, cy + half, top))
        for x in (cx - half, cx + half)
    ]
    return Scene(
        (n, ny, nz),
        materials=table,
        shapes=[
            Box("sand", lo=(0, 0, 0), hi=(n, ny, floor)),
            # the sea: a basin dug in the beach, its water a cell below the beach's top
            Box("void", lo=(0, 0, floor - 3), hi=(n / 4, ny, floor)),
            Box("water", lo=(0, 0, floor - 3), hi=(n / 4, ny, floor - 1)),
            *walls,
            *(
                Cylinder("wet sand", base=(x, y, floor), radius=tower, height=n / 6)
                for x, y in corners
            ),
        ],
        name="sandcastle",
    )


def silo_of(radius: int, height: int, orifice: float, below: int, fill: int | None = None) -> Scene:
    """A flat-bottomed cylindrical silo of ``radius`` and ``height`` cells with a round orifice
    of diameter ``orifice`` in the centre of its floor, which lies ``below`` cells above the
    bottom of the grid; sand fills it ``fill`` cells deep (all of it by default) and drains
    out at the bottom layer. The grid is ``2 radius + 4`` cells wide."""
    n = 2 * radius + 4
    nz = below + 1 + height + 2
    c = n / 2
    fill = height if fill is None else fill
    return Scene(
        (n, n, nz),
        shapes=[
            Box("solid", lo=(0, 0, 0), hi=(n, n, nz)),
            Box("void", lo=(0, 0, 0), hi=(n, n, below)),  # the open space under the floor
            Cylinder("void", base=(c, c, below + 1), radius=radius, height=nz - below - 1),
            Cylinder("void", base=(c, c, below), radius=orifice / 2, height=1),
            Box("sand", lo=(0, 0, below + 1), hi=(n, n, below + 1 + fill), only="void"),
        ],
        drains=[Flow(Box("void", lo=(0, 0, 0), hi=(n, n, 1)), "sand")],
        name="silo",
    )


def silo(n: int = 64, orifice: float | None = None) -> Scene:
    """Sand draining from a flat-bottomed cylindrical silo through a round hole in its floor.

    The hole's diameter is ``orifice`` cells (``n / 10`` by default, at least 2); the silo is
    ``n / 2`` wide, and what falls out leaves at the bottom of the grid. The validation suite
    measures its discharge (:mod:`grainfall.validate.silo`).
    """
    below = n // 8
    height = n - below - 3
    orifice = max(2.0, n / 10) if orifice is None else orifice
    return silo_of(n // 4, height, orifice, below, fill=round(0.8 * height))


BUILTIN: dict[str, Callable[[int], Scene]] = {
    "bowl": bowl,
    "hourglass": hourglass,
    "pile": pile,
    "dam-break": dam_break,
    "layers": layers,
    "silo": silo,
    "volcano": volcano,
    "sandcastle": sandcastle,
    "kettle": kettle,
}
