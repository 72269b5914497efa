"""Materials: what each cell state is, and the table of at most 8 of them a simulation uses.

A material's id is its position in its :class:`MaterialTable`. Ids 0 and 1 are always a void
and a solid: the void is the ambient medium every other fluid is compared with, and the solid
is what the closed-box boundary looks like to the rules.

>>> from grainfall import materials
>>> table = materials.default().with_material(materials.OIL)
>>> table.id("oil")
5
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field

from .core import (
    DEGREES_PER_UNIT,
    MAX_MATERIALS,
    SOLID_ID,
    TEMPERATURE_ZERO,
    VOID_ID,
    heat_units,
)


class Kind(enum.StrEnum):
    """How a material moves. Values are the strings used in files and messages."""

    VOID = "void"  # the ambient medium: moves only as the partner of another cell's move
    SOLID = "solid"  # never moves
    GRANULAR = "granular"  # falls, topples into piles, sinks through lighter fluids
    LIQUID = "liquid"  # falls, topples and spreads sideways until level
    GAS = "gas"  # lighter than the void: rises, and spreads sideways under ceilings


@dataclass(frozen=True)
class Material:
    """One cell state.

    Attributes:
        name: unique within a table; how scenes, files and counts refer to it.
        kind: a :class:`Kind` (or its string value).
        density: kg/m^3, > 0. Decides who sinks through whom: a mobile cell falls or flows
            into a fluid cell of lower density. Densities of a table's mobile materials must
            be distinct.
        color: display colour, ``(r, g, b, a)`` with each in 0..255 (``a`` 255 is opaque).
        mobility: probability, in (0, 1], that a possible sideways move (toppling)
            of this material happens in a step. Falling is always certain.
        repose: for a granular material, its angle of repose in degrees
            (:data:`REPOSE_RANGE`): it then does not topple in the block rules, and the
            sliding pass (:mod:`grainfall.backends.sliding`) lets its heaps stand at that
            angle. None: the lattice's own slopes (45 degrees along the axes, 35.3 along the
            diagonals), as before.
        cohesion: for a granular material with an angle of repose, the height in cells of a
            vertical face it holds (:data:`COHESION_RANGE`; 0: dry, a face slumps to the angle):
            wet sand stands in walls up to that height, and a higher face (one undermined)
            gives way until it is no higher, its grains sliding to the angle below it.
        conductivity: in [0, 1]: how fast a cell of it evens out its temperature with a
            touching cell (1: a pair of such cells of one heat capacity is even after one
            exchange); 0 (the default): it has no temperature (:data:`grainfall.core.HEAT_SALT`
            says how heat moves). A table with such a material has heat.
        heat_capacity: the energy units that warm a cell of it by one unit of temperature
            (:data:`HEAT_CAPACITY_RANGE`).
        temperature: in degrees Celsius, what a cell of it starts at (:data:`TEMPERATURE_RANGE`;
            one unit of the model's temperature is :data:`grainfall.core.DEGREES_PER_UNIT`
            degrees).
        fixed_temperature: its cells stay at ``temperature`` whatever touches them: a heater,
            a cold plate (they give or take any heat; energy is conserved without them).
    """

    name: str
    kind: Kind
    density: float
    color: tuple[int, int, int, int] = (128, 128, 128, 255)
    mobility: float = 1.0
    repose: float | None = None
    cohesion: int = 0
    conductivity: float = 0.0
    heat_capacity: int = 1
    temperature: float = 20.0
    fixed_temperature: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"material name must be a non-empty string, got {self.name!r}")
        try:
            object.__setattr__(self, "kind", Kind(self.kind))
        except ValueError:
            kinds = ", ".join(k.value for k in Kind)
            raise ValueError(
                f"material {self.name!r}: unknown kind {self.kind!r} (expected one of {kinds})"
            ) from None
        if not _is_real(self.density) or not (math.isfinite(self.density) and self.density > 0):
            raise ValueError(
                f"material {self.name!r}: density must be a finite number > 0, got {self.density!r}"
            )
        color = tuple(self.color) if isinstance(self.color, tuple | list) else ()
        if len(color) == 3:
            color = (*color, 255)
        if len(color) != 4 or not all(
            isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 255 for v in color
        ):
            raise ValueError(
                f"material {self.name!r}: color must be 3 or 4 integers in 0..255, "
                f"got {self.color!r}"
            )
        object.__setattr__(self, "color", color)
        if not _is_real(self.mobility) or not (0.0 < self.mobility <= 1.0):
            raise ValueError(
                f"material {self.name!r}: mobility must be in (0, 1], got {self.mobility!r}"
            )
        if self.repose is not None:
            lo, hi = REPOSE_RANGE
            if self.kind is not Kind.GRANULAR:
                raise ValueError(
                    f"material {self.name!r}: repose is for granular materials, "
                    f"not {self.kind.value}"
                )
            if not _is_real(self.repose) or not lo <= self.repose <= hi:
                raise ValueError(
                    f"material {self.name!r}: repose must be an angle in degrees in "
                    f"{lo:g}..{hi:g}, got {self.repose!r}"
                )
        if self.cohesion != 0:
            lo, hi = COHESION_RANGE
            if self.repose is None:
                raise ValueError(
                    f"material {self.name!r}: cohesion is for granular materials with an "
                    "angle of repose (the sliding pass holds its faces)"
                )
            if not (isinstance(self.cohesion, int) and not isinstance(self.cohesion, bool)) or (
                not lo <= self.cohesion <= hi
            ):
                raise ValueError(
                    f"material {self.name!r}: cohesion must be a height in cells in "
                    f"{lo}..{hi}, got {self.cohesion!r}"
                )
        self._check_heat()

    def _check_heat(self) -> None:
        if not _is_real(self.conductivity) or not 0.0 <= self.conductivity <= 1.0:
            raise ValueError(
                f"material {self.name!r}: conductivity must be in [0, 1], got {self.conductivity!r}"
            )
        lo, hi = HEAT_CAPACITY_RANGE
        if not _is_int(self.heat_capacity) or not lo <= self.heat_capacity <= hi:
            raise ValueError(
                f"material {self.name!r}: heat_capacity must be an integer in {lo}..{hi}, "
                f"got {self.heat_capacity!r}"
            )
        if not isinstance(self.fixed_temperature, bool):
            raise ValueError(
                f"material {self.name!r}: fixed_temperature must be true or false, "
                f"got {self.fixed_temperature!r}"
            )
        if self.fixed_temperature and self.conductivity == 0:
            raise ValueError(
                f"material {self.name!r}: a fixed temperature needs a conductivity above 0 "
                "(without one it has no temperature)"
            )
        lo_c, hi_c = TEMPERATURE_RANGE
        top = TEMPERATURE_ZERO + DEGREES_PER_UNIT * (255 // self.heat_capacity)
        if not _is_real(self.temperature) or not lo_c <= self.temperature <= min(hi_c, top):
            raise ValueError(
                f"material {self.name!r}: temperature must be in {lo_c:g}..{min(hi_c, top):g} "
                f"degrees Celsius for a heat capacity of {self.heat_capacity}, "
                f"got {self.temperature!r}"
            )

    @property
    def has_heat(self) -> bool:
        """Whether its cells have a temperature (a conductivity above 0)."""
        return self.conductivity > 0

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "kind": self.kind.value,
            "density": self.density,
            "color": list(self.color),
            "mobility": self.mobility,
            **({"repose": self.repose} if self.repose is not None else {}),
            **({"cohesion": self.cohesion} if self.cohesion else {}),
            **(
                {
                    "conductivity": self.conductivity,
                    "heat_capacity": self.heat_capacity,
                    "temperature": self.temperature,
                    **({"fixed_temperature": True} if self.fixed_temperature else {}),
                }
                if self.has_heat
                else {}
            ),
        }


@dataclass(frozen=True)
class Reaction:
    """Two touching materials that turn into two others: ``a + b -> c + d``.

    Where a cell of ``reactants[0]`` touches one of ``reactants[1]`` by a face, the pair
    becomes ``products[0]`` (where the first was) and ``products[1]`` (where the second was)
    with ``probability / 24`` per step (:data:`grainfall.core.REACTION_EDGES`); a product may
    be its reactant (a catalyst: ``lava + void -> stone + void``). A reaction keeps the number
    of cells (two in, two out) and, of each material, only what its products give back.

    In a table with heat each product keeps the energy of the cell it replaces and gains
    ``heat`` units (``rules.Heat.reacted``), so a reaction with ``heat`` 0 conserves energy,
    one with ``heat > 0`` releases ``2 * heat`` units (burning, quenching), one with ``heat <
    0`` absorbs them; a product where a cell without heat was (the void) starts at its
    material's temperature, and a product without heat takes none.

    Attributes:
        reactants: two different material names.
        products: two material names (any of the table's).
        probability: in (0, 1]: the chance that the pair, drawn in a step, reacts.
        heat: energy units each product gains (negative: loses), an integer in -255..255;
            only in a table with heat.
    """

    reactants: tuple[str, str]
    products: tuple[str, str]
    probability: float = 1.0
    heat: int = 0

    def __post_init__(self) -> None:
        for field_name in ("reactants", "products"):
            names = getattr(self, field_name)
            pair = tuple(names) if isinstance(names, tuple | list) else ()
            if len(pair) != 2 or not all(isinstance(n, str) and n for n in pair):
                raise ValueError(f"reaction {field_name} must be two material names, got {names!r}")
            object.__setattr__(self, field_name, pair)
        if self.reactants[0] == self.reactants[1]:
            raise ValueError(
                f"reaction {self}: the reactants must be two different materials, "
                f"got {self.reactants[0]!r} twice"
            )
        if not _is_real(self.probability) or not (0.0 < self.probability <= 1.0):
            raise ValueError(
                f"reaction {self}: probability must be in (0, 1], got {self.probability!r}"
            )
        lo, hi = REACTION_HEAT_RANGE
        if not _is_int(self.heat) or not lo <= self.heat <= hi:
            raise ValueError(
                f"reaction {self}: heat must be an integer of energy units in {lo}..{hi}, "
                f"got {self.heat!r}"
            )

    def __str__(self) -> str:
        return " + ".join(self.reactants) + " -> " + " + ".join(self.products)

    def to_dict(self) -> dict:
        return {
            "reactants": list(self.reactants),
            "products": list(self.products),
            "probability": self.probability,
            **({"heat": self.heat} if self.heat else {}),
        }

    @classmethod
    def from_dict(cls, data: object, where: str) -> Reaction:
        """Inverse of :meth:`to_dict`; errors start with ``where`` (say ``reactions[0]``)."""
        return _from_fields(cls, data, where, {"reactants", "products"}, {"probability", "heat"})


@dataclass(frozen=True)
class PhaseChange:
    """A material that turns into another as it warms past a temperature, and back as it
    cools below it: ice melts to water at 0 degrees, and water freezes to ice.

    A cell of ``low`` that warms to ``temperature`` stays at it while it takes ``latent``
    energy units more, then becomes ``high``; a cell of ``high`` that cools to it stays at it
    while it gives ``latent`` units up, then becomes ``low`` (the energy a cell holds, its
    material's share included, is conserved: :class:`grainfall.rules.Heat`).

    Attributes:
        low: the material below ``temperature`` (a name).
        high: the material above it (a name); both have a conductivity above 0.
        temperature: degrees Celsius.
        latent: the latent heat, in energy units (an integer, at least 1).
    """

    low: str
    high: str
    temperature: float
    latent: int

    def __post_init__(self) -> None:
        for field_name in ("low", "high"):
            name = getattr(self, field_name)
            if not isinstance(name, str) or not name:
                raise ValueError(f"phase change {field_name} must be a material name, got {name!r}")
        if self.low == self.high:
            raise ValueError(f"phase change {self}: low and high must differ, got {self.low!r}")
        if not _is_real(self.temperature) or not math.isfinite(self.temperature):
            raise ValueError(
                f"phase change {self}: temperature must be a number of degrees Celsius, "
                f"got {self.temperature!r}"
            )
        if not _is_int(self.latent) or self.latent < 1:
            raise ValueError(
                f"phase change {self}: latent must be an integer of energy units >= 1, "
                f"got {self.latent!r}"
            )

    def __str__(self) -> str:
        return f"{self.low} <-> {self.high}"

    def to_dict(self) -> dict:
        return {
            "low": self.low,
            "high": self.high,
            "temperature": self.temperature,
            "latent": self.latent,
        }

    @classmethod
    def from_dict(cls, data: object, where: str) -> PhaseChange:
        """Inverse of :meth:`to_dict`; errors start with ``where`` (say ``phase_changes[0]``)."""
        return _from_fields(cls, data, where, {"low", "high", "temperature", "latent"}, set())


def _from_fields(cls, data: object, where: str, required: set[str], optional: set[str]):
    """``cls(**data)`` for a table of fields read from a file; errors start with ``where``."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{where} must be a table of fields, got {data!r}")
    unknown = set(data) - required - optional
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {', '.join(sorted(unknown))}")
    missing = required - set(data)
    if missing:
        raise ValueError(f"{where}: missing field(s) {', '.join(sorted(missing))}")
    try:
        return cls(**data)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None


#: The angles of repose, in degrees, that a material may ask for: the sliding pass holds
#: heaps within 3 degrees of these (its reach sets the finest slope it resolves).
REPOSE_RANGE = (20.0, 70.0)
#: The heights in cells of a vertical face that a cohesive material may hold (the sliding pass
#: then reads that far down beside a grain).
COHESION_RANGE = (0, 16)
#: The heat capacities a material may have, in energy units per unit of temperature (an aux
#: byte holds a cell's energy, at most 255 units).
HEAT_CAPACITY_RANGE = (1, 4)
#: The heat a reaction may give each of its products, in energy units (a byte's range).
REACTION_HEAT_RANGE = (-255, 255)
#: The temperatures, in degrees Celsius, of the model's 256 units of temperature.
TEMPERATURE_RANGE = (TEMPERATURE_ZERO, TEMPERATURE_ZERO + 255 * DEGREES_PER_UNIT)


def _is_real(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass(frozen=True)
class MaterialTable:
    """An immutable, validated sequence of at most 8 materials; a material's id is its index.

    ``momentum``: falling grains and liquids accelerate (gravity ``1 / FALL_AGE_MAX`` cell per
    step squared, up to one cell per step), each keeping its fall in a byte beside the grid
    (:data:`grainfall.core.FALL_AGE_MAX`, :mod:`grainfall.backends.reference`). Off, every
    falling cell moves one cell per step from the start, as in the seed paper.

    ``reactions``: :class:`Reaction` s between touching materials of the table (at most one
    per pair of reactants, in either order; the solid of id 1 is the box's boundary too, so it
    cannot react: declare another solid for that).

    Heat: where a material has a conductivity above 0, each cell of the table carries its
    energy in an aux byte beside the grid, heat flows between touching cells
    (:data:`grainfall.core.HEAT_SALT`), and ``phase_changes`` (:class:`PhaseChange` s) turn a
    material into another as it warms or cools. The aux byte holds either a fall or an energy,
    so a table has momentum or heat, not both; the solid of id 1 (the boundary) has no heat.
    """

    materials: tuple[Material, ...]
    momentum: bool = False
    reactions: tuple[Reaction, ...] = ()
    phase_changes: tuple[PhaseChange, ...] = ()
    _ids: Mapping[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        mats = tuple(self.materials)
        object.__setattr__(self, "materials", mats)
        if not isinstance(self.momentum, bool):
            raise TypeError(f"momentum must be True or False, got {self.momentum!r}")
        if not all(isinstance(m, Material) for m in mats):
            raise TypeError("a material table holds Material objects only")
        if len(mats) > MAX_MATERIALS:
            raise ValueError(
                f"a material table holds at most {MAX_MATERIALS} materials (3 bits per cell), "
                f"got {len(mats)}: {', '.join(m.name for m in mats)}"
            )
        if (
            len(mats) < 2
            or mats[VOID_ID].kind is not Kind.VOID
            or mats[SOLID_ID].kind is not Kind.SOLID
        ):
            raise ValueError(
                "a material table must start with a void (id 0) and a solid (id 1), got "
                + ", ".join(f"{m.name} ({m.kind.value})" for m in mats[:2])
            )
        ids: dict[str, int] = {}
        for i, m in enumerate(mats):
            if m.name in ids:
                raise ValueError(f"duplicate material name {m.name!r} (ids {ids[m.name]} and {i})")
            ids[m.name] = i
        voids = [m.name for m in mats if m.kind is Kind.VOID]
        if len(voids) > 1:
            raise ValueError(f"a material table has one void, got {len(voids)}: {', '.join(voids)}")
        densities: dict[float, str] = {}
        for m in mats:
            if m.kind is Kind.SOLID:
                continue  # solids never move, so their density decides nothing
            if m.density in densities:
                raise ValueError(
                    f"materials {densities[m.density]!r} and {m.name!r} have the same density "
                    f"{m.density}: densities must be distinct so it is clear which one sinks"
                )
            densities[m.density] = m.name
        object.__setattr__(self, "_ids", ids)
        object.__setattr__(self, "reactions", self._checked_reactions())
        object.__setattr__(self, "phase_changes", self._checked_phase_changes())

    def _checked_reactions(self) -> tuple[Reaction, ...]:
        reactions = tuple(self.reactions) if isinstance(self.reactions, tuple | list) else None
        if reactions is None or not all(isinstance(r, Reaction) for r in reactions):
            raise TypeError(
                f"reactions must be a sequence of Reaction objects, got {self.reactions!r}"
            )
        boundary = self.materials[SOLID_ID].name
        pairs: dict[frozenset[str], Reaction] = {}
        for r in reactions:
            for name in (*r.reactants, *r.products):
                if name not in self._ids:
                    raise ValueError(
                        f"reaction {r}: unknown material {name!r} "
                        f"(this table has: {', '.join(self.names)})"
                    )
            if boundary in r.reactants:
                raise ValueError(
                    f"reaction {r}: {boundary!r} (id {SOLID_ID}) is also the box's boundary and "
                    "cannot react; declare another solid material for it"
                )
            if r.heat and not self.has_heat:
                raise ValueError(
                    f"reaction {r}: heat {r.heat} needs a table with heat (a material with a "
                    "conductivity above 0)"
                )
            pair = frozenset(r.reactants)
            if pair in pairs:
                raise ValueError(f"reactions {pairs[pair]} and {r} have the same reactants")
            pairs[pair] = r
        return reactions

    def _checked_phase_changes(self) -> tuple[PhaseChange, ...]:
        changes = self.phase_changes
        changes = tuple(changes) if isinstance(changes, tuple | list) else None
        if changes is None or not all(isinstance(c, PhaseChange) for c in changes):
            raise TypeError(
                f"phase_changes must be a sequence of PhaseChange objects, got "
                f"{self.phase_changes!r}"
            )
        if self.has_heat and self.momentum:
            raise ValueError(
                "a material table has momentum or heat, not both: a cell's one aux byte holds "
                "its fall or its energy"
            )
        boundary = self.materials[SOLID_ID]
        if boundary.has_heat:
            raise ValueError(
                f"material {boundary.name!r} (id {SOLID_ID}) is also the box's boundary and has "
                "no heat; give the conductivity to another solid material"
            )
        sides: dict[tuple[str, str], PhaseChange] = {}
        for c in changes:
            for name in (c.low, c.high):
                if name not in self._ids:
                    raise ValueError(
                        f"phase change {c}: unknown material {name!r} "
                        f"(this table has: {', '.join(self.names)})"
                    )
                m = self[name]
                if not m.has_heat or m.fixed_temperature:
                    raise ValueError(
                        f"phase change {c}: material {name!r} needs a conductivity above 0 and "
                        "no fixed temperature"
                    )
            for side, name in (("low", c.low), ("high", c.high)):
                if (side, name) in sides:
                    raise ValueError(
                        f"phase changes {sides[side, name]} and {c}: {name!r} is the {side} "
                        "side of both (a material melts or freezes one way)"
                    )
                sides[side, name] = c
            low, high, units = self[c.low], self[c.high], heat_units(c.temperature)
            if not 0 < units * low.heat_capacity + c.latent <= 255:
                raise ValueError(
                    f"phase change {c}: {c.low!r} at {c.temperature:g} degrees with a latent heat "
                    f"of {c.latent} needs {units * low.heat_capacity + c.latent} energy units, "
                    "more than a cell's 255"
                )
            if units * high.heat_capacity - c.latent < 1:
                raise ValueError(
                    f"phase change {c}: {c.high!r} at {c.temperature:g} degrees holds "
                    f"{units * high.heat_capacity} energy units, not more than the latent heat "
                    f"{c.latent}"
                )
        for m in self.materials:
            below, above = sides.get(("high", m.name)), sides.get(("low", m.name))
            if below and above and heat_units(below.temperature) >= heat_units(above.temperature):
                raise ValueError(
                    f"phase changes {below} and {above}: {m.name!r} would exist from "
                    f"{below.temperature:g} to {above.temperature:g} degrees"
                )
            if m.has_heat:
                self._check_within(m, m.temperature, changes, f"material {m.name!r}: temperature")
        return changes

    def _check_within(
        self, m: Material, celsius: float, changes: tuple[PhaseChange, ...], what: str
    ) -> None:
        """Raise ``what ... lies outside ...`` unless ``celsius`` lies within the temperatures
        that ``changes`` leave material ``m``."""
        below = next((c for c in changes if c.high == m.name), None)
        above = next((c for c in changes if c.low == m.name), None)
        lo = heat_units(below.temperature) if below else 0
        hi = heat_units(above.temperature) if above else 255 // m.heat_capacity
        if not lo <= heat_units(celsius) <= hi:
            low, high = (TEMPERATURE_ZERO + u * DEGREES_PER_UNIT for u in (lo, hi))
            raise ValueError(
                f"{what} {celsius:g} lies outside the range its phase changes leave "
                f"{m.name!r} ({low:g}..{high:g} degrees)"
            )

    def energy(self, name: str, celsius: float) -> int:
        """The energy (aux byte) of a cell of material ``name`` at ``celsius`` degrees: its
        heat capacity times the nearest unit of temperature; raises ``ValueError`` unless the
        material holds heat (not fixed) and the temperature lies within its phases."""
        m = self[name]
        if not m.has_heat or m.fixed_temperature:
            raise ValueError(
                f"material {name!r} has no temperature of its own to give a cell (it needs a "
                "conductivity above 0 and no fixed temperature)"
            )
        if not _is_real(celsius) or not math.isfinite(celsius):
            raise ValueError(f"a temperature must be a number of degrees, got {celsius!r}")
        self._check_within(m, celsius, self.phase_changes, "temperature")
        return heat_units(celsius) * m.heat_capacity

    def __len__(self) -> int:
        return len(self.materials)

    def __iter__(self) -> Iterator[Material]:
        return iter(self.materials)

    def __getitem__(self, key: int | str) -> Material:
        """A material by id or by name."""
        if isinstance(key, str):
            return self.materials[self.id(key)]
        return self.materials[key]

    @property
    def names(self) -> list[str]:
        return [m.name for m in self.materials]

    def id(self, name: str) -> int:
        """The id of the material called ``name``."""
        try:
            return self._ids[name]
        except KeyError:
            raise KeyError(
                f"unknown material {name!r} (this table has: {', '.join(self.names)})"
            ) from None

    def with_material(self, material: Material) -> MaterialTable:
        """A new table with ``material`` appended (its id is ``len(self)``)."""
        return dataclasses.replace(self, materials=(*self.materials, material))

    def without_repose(self) -> MaterialTable:
        """A new table whose granular materials have no angle of repose (nor cohesion): they
        topple in the block rules and heap at the lattice's slopes (45 degrees along the axes,
        35.3 along the diagonals), with no sliding pass to run."""
        return dataclasses.replace(
            self,
            materials=tuple(
                dataclasses.replace(m, repose=None, cohesion=0) for m in self.materials
            ),
        )

    def with_momentum(self) -> MaterialTable:
        """A new table whose falling grains and liquids accelerate (:attr:`momentum`)."""
        return dataclasses.replace(self, momentum=True)

    def without_momentum(self) -> MaterialTable:
        """A new table whose falling cells move one cell per step from the start (the seed
        paper's rules)."""
        return dataclasses.replace(self, momentum=False)

    def with_reactions(self, *reactions: Reaction) -> MaterialTable:
        """A new table with ``reactions`` added to its own."""
        return dataclasses.replace(self, reactions=(*self.reactions, *reactions))

    def without_reactions(self) -> MaterialTable:
        """A new table in which nothing reacts."""
        return dataclasses.replace(self, reactions=())

    def with_phase_changes(self, *changes: PhaseChange) -> MaterialTable:
        """A new table with ``changes`` added to its own."""
        return dataclasses.replace(self, phase_changes=(*self.phase_changes, *changes))

    def without_heat(self) -> MaterialTable:
        """A new table in which nothing has a temperature (no conductivity, no fixed
        temperature, no phase changes, no heat of reactions)."""
        return dataclasses.replace(
            self,
            materials=tuple(
                dataclasses.replace(m, conductivity=0.0, fixed_temperature=False)
                for m in self.materials
            ),
            reactions=tuple(dataclasses.replace(r, heat=0) for r in self.reactions),
            phase_changes=(),
        )

    @property
    def has_heat(self) -> bool:
        """Whether a material of this table has a temperature (a conductivity above 0)."""
        return any(m.has_heat for m in self.materials)

    @property
    def has_aux(self) -> bool:
        """Whether a grid of this table carries an aux byte per cell beside it: a fall
        (momentum) or an energy (heat)."""
        return self.momentum or self.has_heat

    def to_dict(self) -> dict:
        return {
            "materials": [m.to_dict() for m in self.materials],
            **({"momentum": True} if self.momentum else {}),
            **({"reactions": [r.to_dict() for r in self.reactions]} if self.reactions else {}),
            **(
                {"phase_changes": [c.to_dict() for c in self.phase_changes]}
                if self.phase_changes
                else {}
            ),
        }

    @classmethod
    def from_dict(cls, data: Mapping) -> MaterialTable:
        """Inverse of :meth:`to_dict`; errors name the offending entry."""
        entries = data.get("materials") if isinstance(data, Mapping) else None
        if not isinstance(entries, list):
            raise ValueError("a material table needs a 'materials' list")
        momentum = data.get("momentum", False)
        if not isinstance(momentum, bool):
            raise ValueError(
                f"a material table's 'momentum' must be true or false, got {momentum!r}"
            )
        mats = []
        for i, entry in enumerate(entries):
            if not isinstance(entry, Mapping):
                raise ValueError(f"materials[{i}] must be a table of fields, got {entry!r}")
            optional = {"color", "mobility", "repose", "cohesion", "conductivity",
                        "heat_capacity", "temperature", "fixed_temperature"}  # fmt: skip
            fields = _from_fields(dict, entry, f"materials[{i}]", {"name", "kind", "density"},
                                  optional)  # fmt: skip
            mats.append(Material(**fields))
        listed = {}
        for key in ("reactions", "phase_changes"):
            listed[key] = data.get(key, [])
            if not isinstance(listed[key], list):
                raise ValueError(f"a material table's {key!r} must be a list, got {listed[key]!r}")
        reactions = tuple(
            Reaction.from_dict(r, f"reactions[{i}]") for i, r in enumerate(listed["reactions"])
        )
        changes = tuple(
            PhaseChange.from_dict(c, f"phase_changes[{i}]")
            for i, c in enumerate(listed["phase_changes"])
        )
        return cls(tuple(mats), momentum, reactions, changes)


VOID = Material("void", Kind.VOID, 1.2, (0, 0, 0, 0))
SOLID = Material("solid", Kind.SOLID, 2500.0, (120, 120, 130, 255))
WATER = Material("water", Kind.LIQUID, 1000.0, (40, 110, 220, 150))
GAS = Material("gas", Kind.GAS, 0.6, (220, 220, 240, 40))
#: Dry sand: it stands at 33 degrees (dry sand: 30-35).
SAND = Material("sand", Kind.GRANULAR, 1600.0, (220, 190, 110, 255), repose=33.0)
#: A heavy granular material that stands at 38 degrees (gravel: 35-40); its mobility halves
#: its toppling where it has no angle of repose (:meth:`MaterialTable.without_repose`).
GRAVEL = Material("gravel", Kind.GRANULAR, 2700.0, (110, 100, 95, 255), mobility=0.5, repose=38.0)
#: A light liquid that floats on water.
OIL = Material("oil", Kind.LIQUID, 850.0, (160, 120, 20, 200))

#: Molten rock: a heavy, sluggish liquid (basalt lava: about 2700 kg/m^3).
LAVA = Material("lava", Kind.LIQUID, 2700.0, (255, 96, 16, 255), mobility=0.25)
#: Sand wet by water: it stands at 45 degrees and holds vertical faces 12 cells high (a
#: sandcastle's walls), heavier than dry sand for the water in its pores.
WET_SAND = Material(
    "wet sand", Kind.GRANULAR, 1900.0, (150, 120, 70, 255), repose=45.0, cohesion=12
)
#: Sand that touches water gets wet (the water stays: a sea wets its shore and is not used up).
WETTING = Reaction(("sand", "water"), ("wet sand", "water"))
#: Wet sand in the open air dries, slowly.
DRYING = Reaction(("wet sand", "void"), ("sand", "void"), probability=0.005)
#: Rock that lava cools to, as loose grains that heap at 40 degrees (scoria, rubble).
STONE = Material("stone", Kind.GRANULAR, 3000.0, (70, 62, 60, 255), repose=40.0)
#: Water boiled to vapour: a gas.
STEAM = Material("steam", Kind.GAS, 0.6, (235, 235, 245, 70))
#: Lava that touches water quenches to stone and boils the water to steam.
QUENCH = Reaction(("lava", "water"), ("stone", "steam"))
#: Lava in the open air crusts over, slowly.
CRUST = Reaction(("lava", "void"), ("stone", "void"), probability=0.05)


#: Water with heat: it conducts, and takes twice the energy of ice to warm by a degree.
THERMAL_WATER = dataclasses.replace(WATER, conductivity=0.5, heat_capacity=2)
#: Steam with heat, at 100 degrees when it boils off (:data:`BOILING`).
THERMAL_STEAM = dataclasses.replace(STEAM, conductivity=1.0, heat_capacity=2, temperature=100.0)
#: Frozen water: a solid that melts at 0 degrees (:data:`MELTING`) to :data:`THERMAL_WATER`.
ICE = Material("ice", Kind.SOLID, 917.0, (200, 230, 255, 220), conductivity=0.5, temperature=-20.0)
#: Ice melts to water (with heat) at 0 degrees, taking 40 energy units a cell: the energy that
#: warms a cell of ice by 160 degrees, as with real ice (334 kJ/kg over 2.1 kJ/kg/K).
MELTING = PhaseChange("ice", "water", 0.0, 40)
#: Water (with heat) boils to steam (with heat) at 100 degrees, taking 90 energy units a cell:
#: the energy that warms a cell of water by 180 degrees, a third of water's real latent heat
#: (a cell's byte cannot hold more beside its range of temperature).
BOILING = PhaseChange("water", "steam", 100.0, 90)
#: A solid held at 200 degrees: a hot plate.
HOT_PLATE = Material(
    "hot plate", Kind.SOLID, 7800.0, (200, 60, 30, 255), conductivity=1.0, temperature=200.0,
    fixed_temperature=True,
)  # fmt: skip
#: A solid held at 0 degrees: a cold plate, a lid that steam condenses on.
COLD_PLATE = Material(
    "cold plate", Kind.SOLID, 2700.0, (150, 170, 200, 255), conductivity=1.0, temperature=0.0,
    fixed_temperature=True,
)  # fmt: skip


def default() -> MaterialTable:
    """The default table of ``docs/design.md``: 0 void, 1 solid, 2 water, 3 gas, 4 sand."""
    return MaterialTable((VOID, SOLID, WATER, GAS, SAND))
