"""The renderer: golden images, colours where the materials are, determinism."""

from pathlib import Path

import numpy as np
import pytest

from grainfall import Simulation, materials, render, scenes
from grainfall.core import FALL_AGE_MAX, fall_byte
from grainfall.errors import InputError

GOLDEN = Path(__file__).parent / "golden"
SIZE = (160, 120)
TOLERANCE = 2.0  # mean absolute difference per channel, in 0..255


def golden_scenes():
    pile = scenes.builtin("pile", 24).simulation(seed=0)
    pile.step(300)
    layered = scenes.builtin("layers", 16).simulation(seed=0)
    layered.step(150)
    bowl = Simulation(scenes.bowl(32))
    bowl.step(40)
    return {
        "pile": (pile.cells, pile.materials),
        "layers": (layered.cells, layered.materials),
        "bowl": (bowl.cells, bowl.materials),
    }


@pytest.mark.parametrize("name", ["pile", "layers", "bowl"])
def test_golden_images(name, regenerate_golden, output_dir):
    cells, table = golden_scenes()[name]
    pixels = render.image(cells, table, size=SIZE)
    path = GOLDEN / f"{name}.png"
    if regenerate_golden:
        render.save_png(pixels, path)
    import imageio.v3 as iio

    expected = iio.imread(path)
    difference = np.abs(pixels.astype(int) - expected.astype(int))
    if difference.mean() > TOLERANCE:
        render.save_png(pixels, output_dir / f"{name}-actual.png")
        render.save_png((255 - np.minimum(255, 4 * difference)).astype(np.uint8),
                        output_dir / f"{name}-diff.png")  # fmt: skip
        pytest.fail(
            f"{name}: mean difference {difference.mean():.2f} > {TOLERANCE}; actual and diff "
            f"images are in {output_dir} (pytest --regenerate-golden accepts the new look)"
        )


def hue_pixels(pixels, colour, tolerance=0.06):
    """Pixels whose chromaticity (colour / its sum) is that of ``colour``: shading changes
    brightness, not hue."""
    rgb = pixels.reshape(-1, 3).astype(float) + 1
    target = np.array(colour[:3], float) + 1
    return int(
        (np.abs(rgb / rgb.sum(1, keepdims=True) - target / target.sum()) < tolerance).all(1).sum()
    )


def test_materials_appear_in_their_colours_where_the_grid_has_them():
    table = materials.default()
    cells = np.zeros((24, 32, 32), np.uint8)
    cells[:6, :, :16] = table.id("sand")  # left half (low x)
    cells[:6, :, 16:] = table.id("solid")  # right half
    camera = render.Camera(azimuth=0, elevation=60)  # looking along +y: x runs left to right
    pixels = render.image(cells, table, camera, size=(200, 150))
    left, right = pixels[:, :100], pixels[:, 100:]
    sand, solid = table["sand"].color, table["solid"].color
    assert hue_pixels(left, sand) > 2000 and hue_pixels(right, sand) < 200
    assert hue_pixels(right, solid) > 2000
    empty = render.image(np.zeros_like(cells), table, camera, size=(200, 150))
    assert hue_pixels(empty, sand) == 0


def test_water_is_see_through_and_blue():
    table = materials.default()
    cells = np.zeros((12, 24, 24), np.uint8)
    cells[:2] = table.id("sand")
    cells[2:6] = table.id("water")
    pixels = render.image(cells, table, render.Camera(elevation=70), size=(120, 90))
    centre = pixels[30:60, 40:80].reshape(-1, 3).astype(int)
    assert (centre[:, 2] > centre[:, 0]).mean() > 0.9  # blue dominates
    dry = cells.copy()
    dry[2:6] = 0
    sand_only = render.image(dry, table, render.Camera(elevation=70), size=(120, 90))
    assert not np.array_equal(pixels, sand_only)


def test_with_speeds_a_cell_is_drawn_by_how_fast_it_falls():
    """A block of sand at rest in its colour, the same block at the top speed in FAST's, at
    half of it in between; walls and tags unchanged."""
    table = materials.default().with_momentum()
    cells = np.zeros((24, 32, 32), np.uint8)
    cells[:6, :, :16] = table.id("sand") | 0b1000  # a tag: drawn as its material
    cells[:6, :, 16:] = table.id("solid")
    camera = render.Camera(azimuth=0, elevation=60)
    left, right = (slice(None), slice(0, 100)), (slice(None), slice(100, 200))
    fast = tuple(round(255 * c) for c in render.FAST)
    sand = table["sand"].color
    at_rest = render.image(cells, table, camera, (200, 150), speed=np.zeros_like(cells))
    assert np.array_equal(at_rest, render.image(cells, table, camera, (200, 150)))
    speeds = np.zeros_like(cells)
    speeds[cells & 7 == table.id("sand")] = fall_byte(FALL_AGE_MAX, 0)
    falling = render.image(cells, table, camera, (200, 150), speed=speeds)
    assert hue_pixels(falling[left], fast) > 2000 and hue_pixels(falling[left], sand) < 200
    assert np.array_equal(falling[right], at_rest[right])  # the solid half, unchanged
    speeds[speeds > 0] = fall_byte(FALL_AGE_MAX // 2, 0)
    half = render.image(cells, table, camera, (200, 150), speed=speeds)
    red = [p[left][..., 0].astype(int).mean() - p[left][..., 2].astype(int).mean()
           for p in (at_rest, half, falling)]  # fmt: skip
    assert red[0] < red[1] < red[2]
    with pytest.raises(InputError, match="speed must be the cells' aux bytes, uint8 of shape"):
        render.image(cells, table, camera, (20, 15), speed=speeds[:3])


def test_with_temperatures_a_cell_that_has_one_is_drawn_by_it():
    """Ice at -40 degrees blue, at 240 red; walls (no heat) unchanged; NaN for no heat."""
    table = materials.MaterialTable((materials.VOID, materials.SOLID, materials.ICE))
    cells = np.zeros((24, 32, 32), np.uint8)
    cells[:6, :, :16] = table.id("ice")
    cells[:6, :, 16:] = table.id("solid")
    camera = render.Camera(azimuth=0, elevation=60)
    left, right = (slice(None), slice(0, 100)), (slice(None), slice(100, 200))
    degrees = np.full(cells.shape, np.nan)
    pictures = {}
    for t in (-40.0, 240.0):
        degrees[cells == table.id("ice")] = t
        pictures[t] = render.image(cells, table, camera, (200, 150), temperature=degrees)
    plain = render.image(cells, table, camera, (200, 150))
    blue, red = (pictures[t][left].astype(int) for t in (-40.0, 240.0))
    assert ((blue[..., 2] - blue[..., 0]) > 60).sum() > 2000, "cold: blue"
    assert ((red[..., 0] - red[..., 2]) > 60).sum() > 2000, "hot: red"
    assert ((blue[..., 0] - blue[..., 2]) > 60).sum() == 0
    assert np.array_equal(pictures[240.0][right], plain[right])  # the solid half, unchanged
    with pytest.raises(InputError, match="temperature must be the cells' degrees, floats"):
        render.image(cells, table, camera, (20, 15), temperature=degrees[:3])
    with pytest.raises(InputError, match="by speed or by temperature, not both"):
        render.image(cells, table, camera, (20, 15), speed=np.zeros_like(cells),
                     temperature=degrees)  # fmt: skip


def test_same_input_same_image_and_the_default_camera_frames_the_grid():
    cells = scenes.bowl(24)
    a = render.image(cells, size=(100, 80))
    assert np.array_equal(a, render.image(cells, size=(100, 80)))
    background = a[0, 0]
    rows, cols = np.nonzero(np.abs(a.astype(int) - background).sum(2) > 30)
    assert rows.min() > 0 and rows.max() < 79 and cols.min() > 0 and cols.max() < 99


@pytest.mark.parametrize(
    "kwargs, message",
    [({"fov": 0.5}, "fov"), ({"elevation": 95}, "elevation"), ({"distance": -3}, "distance")],
)
def test_bad_cameras_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        render.Camera(**kwargs)
