"""Backends: interchangeable engines that step a grid, and the registry that finds them.

Adding a backend is one module with a :class:`~grainfall.backends.base.Backend` subclass and
one line in :data:`REGISTRY`. Modules are imported only when asked for, so an optional
backend's dependencies are never needed by the others.
"""

from __future__ import annotations

import importlib

from ..errors import InputError
from .base import Backend, BackendUnavailable, Traffic

#: Backend name -> ``"module:Class"``, in order of preference for ``backend="auto"``.
REGISTRY: dict[str, str] = {
    "cuda": "grainfall.backends.cuda:CudaBackend",  # NVIDIA GPUs first
    "wgpu": "grainfall.backends.webgpu:WgpuBackend",
    "cpu": "grainfall.backends.cpu:CpuBackend",
    "reference": "grainfall.backends.reference:ReferenceBackend",
}

__all__ = ["REGISTRY", "Backend", "BackendUnavailable", "Traffic", "available", "get", "resolve"]


def get(name: str) -> type[Backend]:
    """The backend class registered as ``name``."""
    if name not in REGISTRY:
        raise InputError(f"unknown backend {name!r} (expected one of: auto, {', '.join(REGISTRY)})")
    module, cls = REGISTRY[name].split(":")
    try:
        return getattr(importlib.import_module(module), cls)
    except Exception as exc:  # an optional dependency may fail in its own ways (a missing
        # CUDA runtime raises DynamicLibNotFoundError): the backend is then unavailable
        reason = " ".join(str(exc).split())
        raise BackendUnavailable(f"backend {name!r} cannot be imported: {reason}") from exc


def available() -> dict[str, str]:
    """Backends that can run here: name -> description of the device each one uses."""
    found = {}
    for name in REGISTRY:
        try:
            found[name] = get(name).probe()
        except BackendUnavailable:
            continue
    return found


def resolve(name: str) -> type[Backend]:
    """The class for ``name``; ``"auto"`` picks the first backend of the registry that is
    available and wants to be picked automatically (wgpu only on a real GPU)."""
    if name != "auto":
        cls = get(name)
        cls.probe()
        return cls
    for candidate in REGISTRY:
        try:
            cls = get(candidate)
            cls.probe(automatic=True)
            return cls
        except BackendUnavailable:
            continue
    raise BackendUnavailable("no backend is available")  # pragma: no cover - reference always is
