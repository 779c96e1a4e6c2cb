"""Geometry of cages and meshes in numpy: validation, topology, normals, rotations, checks.

:mod:`.cage` validates cages (closed triangle cages in 3D, closed polygons in 2D) and caches
their rest-shape quantities; :mod:`.cage_checks` reports every problem of a cage at once;
:mod:`.mesh` holds incidences, area vectors, normals and unit vectors; :mod:`.rotations` the
log, exponential, Cayley and polar maps. Nothing here knows coordinates or bindings.
"""
