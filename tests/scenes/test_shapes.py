import numpy as np
import pytest

from grainfall.scenes import Bowl, Box, Cone, Cylinder, Funnel, Sphere

GRID = (20, 20, 20)  # (nz, ny, nx)


def cells_of(shape):
    region, mask = shape.mask(GRID)
    out = np.zeros(GRID, bool)
    out[region] = mask
    return out


def test_box_covers_the_cells_whose_centres_are_inside():
    out = cells_of(Box("sand", lo=(2, 3, 4), hi=(6, 8, 10)))
    z, y, x = np.nonzero(out)
    assert (x.min(), x.max(), y.min(), y.max(), z.min(), z.max()) == (2, 5, 3, 7, 4, 9)


def test_sphere_volume_is_close_to_four_thirds_pi_r_cubed():
    out = cells_of(Sphere("sand", center=(10, 10, 10), radius=6))
    assert abs(out.sum() - 4 / 3 * np.pi * 6**3) < 0.03 * out.sum()


def test_cylinder_and_cones_point_the_right_way():
    cyl = cells_of(Cylinder("solid", base=(10, 10, 2), radius=4, height=10))
    assert cyl[2:12].sum(axis=(1, 2)).std() == 0 and not cyl[13:].any()
    up = cells_of(Cone("sand", base=(10, 10, 0), radius=8, height=16)).sum(axis=(1, 2))
    down = cells_of(Cone("sand", base=(10, 10, 20), radius=8, height=-16)).sum(axis=(1, 2))
    assert up[0] > up[8] > up[14] and down[19] > down[11] > down[5]


def test_bowl_is_a_hollow_hemisphere_below_its_rim():
    out = cells_of(Bowl("solid", center=(10, 10, 12), radius=8, thickness=2))
    assert not out[12:].any()  # nothing above the rim
    assert not out[8:12, 9:11, 9:11].any()  # hollow
    assert out[4:6, 9:11, 9:11].any()  # a bottom


def test_funnel_has_an_open_outlet_and_widens_upwards():
    out = cells_of(
        Funnel("solid", outlet=(10, 10, 2), outlet_radius=2, top_radius=8, height=12, thickness=1.5)
    )
    assert not out[:, 10, 10].any()  # the axis is open
    widths = [np.ptp(np.nonzero(out[z, 10])[0]) for z in (3, 8, 13)]
    assert widths[0] < widths[1] < widths[2]


def test_round_trip_through_dict():
    from grainfall.scenes.shapes import shape_from_dict

    shape = Funnel("solid", outlet=(1, 2, 3), top_radius=5, only="void")
    assert shape_from_dict(shape.to_dict(), "here", base_dir=None) == shape


@pytest.mark.parametrize(
    "data, message",
    [
        ({"type": "pyramid", "material": "sand"}, r"here.type: unknown shape 'pyramid'"),
        (
            {"type": "sphere", "material": "sand", "radius": "big"},
            r"here.radius: expected a number",
        ),
        ({"type": "box", "material": "sand", "lo": [0, 0]}, r"here.lo: expected 3 numbers"),
        ({"type": "box", "material": "sand", "size": 3}, r"unknown field\(s\) size for a box"),
        ({"type": "box"}, r"a box needs 'material'"),
        ({"type": "mix", "materials": ["sand"], "weights": [1, 2]}, r"here.weights: expected 1"),
        ({"type": "sphere", "material": "sand", "radius": 2}, r"a sphere needs 'center'"),
        ({"type": "box", "material": "sand", "lo": [0, 0, 0]}, r"a box needs 'hi'"),
        ({"type": "cylinder", "material": "sand", "radius": 2}, r"a cylinder needs 'base'"),
    ],
)
def test_bad_shapes_are_named(data, message):
    from grainfall.scenes import SceneError
    from grainfall.scenes.shapes import shape_from_dict

    with pytest.raises(SceneError, match=message):
        shape_from_dict(data, "here", base_dir=None)
