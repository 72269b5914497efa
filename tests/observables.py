"""Measurements on grids that the physics tests share."""

import numpy as np


def heightmap(cells: np.ndarray, material: int) -> np.ndarray:
    """Height of the top cell of ``material`` in each (y, x) column (0 where absent)."""
    occupied = (cells & 7) == material
    top = cells.shape[0] - np.argmax(occupied[::-1], axis=0)
    return np.where(occupied.any(axis=0), top, 0)
