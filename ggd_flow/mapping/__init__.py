"""Mapping: the 3D Gaussian map, its differentiable renderer and its losses (docs/mapping.md).

Submodules are imported directly; nothing is re-exported here, so that e.g. ``ggd_flow.mapping.rasterize``
stays the module and is not shadowed by its function of the same name.
"""
