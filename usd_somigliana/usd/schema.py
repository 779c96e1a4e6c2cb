"""The vocabulary of the SomiglianaBindingAPI schema: property names, value types, fallbacks.

Every ``somigliana:*`` property that the writer, the readers, the checkers and the command
line use is named here once (see docs/schema.md and ``schemas/schema.usda``). The evaluation
parameters come from the core's table (:mod:`usd_somigliana.parameters`) and the coordinate
kinds from :mod:`usd_somigliana.kinds`; this module only adds what USD needs on top: Sdf
value types, the bind data, and the fallbacks as USD stores them (tests/test_schema.py
checks that they agree with the registered schema).
"""

from __future__ import annotations

from pxr import Sdf

from ..kinds import KIND_NAMES
from ..parameters import NAMESPACE, PARAMETERS, Parameter
from ._registration import SCHEMA_NAME

__all__ = [
    "BIND_DATA",
    "COORDINATE_KINDS",
    "FORMAT_VERSION",
    "PARAMETERS_BY_ATTRIBUTE",
    "PARAMETER_FALLBACKS",
    "SCHEMA_NAME",
    "is_bound",
    "value_type",
]

#: Layout version written to ``somigliana:formatVersion``; readers refuse others.
FORMAT_VERSION = 1

#: Allowed values of ``somigliana:coordinates`` (the kinds of :mod:`usd_somigliana.kinds`).
COORDINATE_KINDS = KIND_NAMES

# --- property names --------------------------------------------------------------------

CAGE = f"{NAMESPACE}:cage"
FORMAT_VERSION_ATTR = f"{NAMESPACE}:formatVersion"
COORDINATES = f"{NAMESPACE}:coordinates"
BIND_TIME = f"{NAMESPACE}:bindTime"
CAGE_REST_POINTS = f"{NAMESPACE}:cageRestPoints"
CAGE_FACE_COUNT = f"{NAMESPACE}:cageFaceCount"
CAGE_TOPOLOGY_HASH = f"{NAMESPACE}:cageTopologyHash"
GEOM_BIND_TRANSFORM = f"{NAMESPACE}:geomBindTransform"
CAGE_BIND_TRANSFORM = f"{NAMESPACE}:cageBindTransform"
REST_POINTS = f"{NAMESPACE}:restPoints"
VERTEX_COORDINATES = f"{NAMESPACE}:vertexCoordinates"
VERTEX_COORDINATES_SHAPE = f"{NAMESPACE}:vertexCoordinatesShape"
FACE_COORDINATES = f"{NAMESPACE}:faceCoordinates"
FACE_COORDINATES_SHAPE = f"{NAMESPACE}:faceCoordinatesShape"

_T = Sdf.ValueTypeNames

#: Bind data: written by :func:`usd_somigliana.usd.bind` only, uniform, no schema fallback.
BIND_DATA = {
    FORMAT_VERSION_ATTR: _T.Int,
    COORDINATES: _T.Token,
    BIND_TIME: _T.Double,
    CAGE_REST_POINTS: _T.Point3fArray,
    CAGE_FACE_COUNT: _T.Int,
    CAGE_TOPOLOGY_HASH: _T.String,
    GEOM_BIND_TRANSFORM: _T.Matrix4d,
    CAGE_BIND_TRANSFORM: _T.Matrix4d,
    REST_POINTS: _T.Point3fArray,
    VERTEX_COORDINATES: _T.FloatArray,
    VERTEX_COORDINATES_SHAPE: _T.IntArray,
    FACE_COORDINATES: _T.FloatArray,
    FACE_COORDINATES_SHAPE: _T.IntArray,
}

#: The evaluation parameters by USD attribute name, in the table's order.
PARAMETERS_BY_ATTRIBUTE: dict[str, Parameter] = {p.attribute: p for p in PARAMETERS}

#: The schema fallback of every evaluation parameter, as USD stores it (tokens for choices).
PARAMETER_FALLBACKS = {p.attribute: p.usd_fallback for p in PARAMETERS}


def value_type(entry: Parameter):
    """The ``Sdf.ValueTypeName`` of a parameter's attribute."""
    return Sdf.ValueTypeNames.Find(entry.value_type)


def is_bound(prim) -> bool:
    """True when the prim has SomiglianaBindingAPI in its applied schemas (read from the
    ``apiSchemas`` metadata, so it works without the plugin)."""
    return SCHEMA_NAME in prim.GetPrimTypeInfo().GetAppliedAPISchemas()
