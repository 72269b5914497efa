"""The interactive browser viewer: ``grainfall view``. See :mod:`grainfall.viewer.server`."""
