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

from ..compression import LAYOUT_ARRAYS, NESTED_ARRAYS
from ..kinds import KIND_NAMES
from ..parameters import NAMESPACE, PARAMETERS, Parameter, parameter
from ..util.checks import ParameterError
from ._registration import SCHEMA_NAME

__all__ = [
    "BIND_DATA",
    "COMPRESSED_DATA",
    "COMPRESSED_FORMAT",
    "COORDINATE_KINDS",
    "DENSE_FORMAT",
    "FORMAT_ARRAYS",
    "FORMAT_DATA",
    "FORMAT_VERSION",
    "NAMED_SCHEMA_NAME",
    "NESTED_ATTRIBUTES",
    "NESTED_DATA",
    "NESTED_FORMAT",
    "OPTIONAL_BIND_DATA",
    "PARAMETERS_BY_ATTRIBUTE",
    "PARAMETER_FALLBACKS",
    "READABLE_FORMATS",
    "SCHEMA_NAME",
    "BindingView",
    "binding_label",
    "binding_names",
    "binding_view",
    "check_binding_name",
    "extension_values",
    "has_binding",
    "is_bound",
    "property_name",
    "usd_prim",
    "value_type",
    "view_name",
]

#: The newest layout of the bind data, ``somigliana:formatVersion``: 1 stores the coordinate
#: arrays dense, 2 compressed in flat blocks (the arrays of :data:`COMPRESSED_DATA`), 3 in a
#: nested layout (:data:`NESTED_DATA`). A bind writes the oldest version that holds its
#: binding (1 for dense ones, which readers of version 1 still read); readers read
#: :data:`READABLE_FORMATS` and refuse others.
FORMAT_VERSION = 3
DENSE_FORMAT = 1
COMPRESSED_FORMAT = 2
NESTED_FORMAT = 3
READABLE_FORMATS = (DENSE_FORMAT, COMPRESSED_FORMAT, NESTED_FORMAT)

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
#: The attribute that names the prims' weight primvar (the ``weight_primvar`` parameter).
WEIGHT_PRIMVAR = parameter("weight_primvar").attribute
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

TOLERANCE = f"{NAMESPACE}:tolerance"

#: The compressed binding's layout (:data:`usd_somigliana.compression.LAYOUT_ARRAYS`) as
#: ``somigliana:compressed:<name>`` attributes, layout name -> attribute name.
COMPRESSED_ARRAYS = {name: f"{NAMESPACE}:compressed:{name}" for name in LAYOUT_ARRAYS}

#: Bind data of formatVersion 2 (compressed) bindings, besides :data:`BIND_DATA` (whose
#: coordinate arrays are then empty, their shape attributes still the dense shapes).
COMPRESSED_DATA = {
    TOLERANCE: _T.Double,
    **{attr: _T.FloatArray if name.endswith("Factors") else _T.IntArray
       for name, attr in COMPRESSED_ARRAYS.items()},
}

#: The nested binding's arrays (:data:`usd_somigliana.compression.NESTED_ARRAYS`) as
#: ``somigliana:nested:<name>`` attributes, array name -> attribute name.
NESTED_ATTRIBUTES = {name: f"{NAMESPACE}:nested:{name}" for name in NESTED_ARRAYS}

#: Bind data of formatVersion 3 (nested) bindings, besides :data:`BIND_DATA` (whose
#: coordinate arrays are then empty, their shape attributes still the dense shapes).
NESTED_DATA = {
    TOLERANCE: _T.Double,
    **{attr: (_T.DoubleArray if name == "interpolationFactors" else _T.FloatArray
              if name.endswith("Factors") else _T.IntArray)
       for name, attr in NESTED_ATTRIBUTES.items()},
}

#: The arrays of each compressed format version, array name -> attribute name.
FORMAT_ARRAYS = {COMPRESSED_FORMAT: COMPRESSED_ARRAYS, NESTED_FORMAT: NESTED_ATTRIBUTES}

#: The bind data of each compressed format version besides :data:`BIND_DATA`.
FORMAT_DATA = {COMPRESSED_FORMAT: COMPRESSED_DATA, NESTED_FORMAT: NESTED_DATA}

EXTENDED_POINTS = f"{NAMESPACE}:extendedPoints"
EXTENDED_FACES = f"{NAMESPACE}:extendedFaces"
EXTENDED_OFFSETS = f"{NAMESPACE}:extendedOffsets"
EXTENDED_CATEGORIES = f"{NAMESPACE}:extendedCategories"
EXTENDED_DISTANCES = f"{NAMESPACE}:extendedDistances"

#: Bind data of points bound outside, on, or in an overlap of the cage (``outside="extend"``,
#: :mod:`usd_somigliana.binding.extension`): written by every bind (empty when there are none), read
#: when present (bindings made before they existed have none).
OPTIONAL_BIND_DATA = {
    EXTENDED_POINTS: _T.IntArray,
    EXTENDED_FACES: _T.IntArray,
    EXTENDED_OFFSETS: _T.Vector3fArray,
    EXTENDED_CATEGORIES: _T.IntArray,
    EXTENDED_DISTANCES: _T.FloatArray,
}


def extension_values(extension) -> dict:
    """The ``somigliana:extended*`` values of an extension (or of none: empty arrays)."""
    import numpy as np
    from pxr import Vt

    if extension is None:
        return {EXTENDED_POINTS: Vt.IntArray(), EXTENDED_FACES: Vt.IntArray(),
                EXTENDED_OFFSETS: Vt.Vec3fArray(), EXTENDED_CATEGORIES: Vt.IntArray(),
                EXTENDED_DISTANCES: Vt.FloatArray()}
    return {
        EXTENDED_POINTS: Vt.IntArray.FromNumpy(extension.index.astype(np.int32)),
        EXTENDED_FACES: Vt.IntArray.FromNumpy(extension.face.astype(np.int32)),
        EXTENDED_OFFSETS: Vt.Vec3fArray.FromNumpy(extension.offset.astype(np.float32)),
        EXTENDED_CATEGORIES: Vt.IntArray.FromNumpy(extension.category.astype(np.int32)),
        EXTENDED_DISTANCES: Vt.FloatArray.FromNumpy(extension.distance.astype(np.float32)),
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
    ``apiSchemas`` metadata, so it works without the plugin); for a :class:`BindingView`,
    when its named binding's SomiglianaNamedBindingAPI:<name> is applied."""
    if isinstance(prim, BindingView):
        return prim.schema in prim.prim.GetPrimTypeInfo().GetAppliedAPISchemas()
    return SCHEMA_NAME in prim.GetPrimTypeInfo().GetAppliedAPISchemas()


# --- named bindings ----------------------------------------------------------------------

#: The multiple-apply schema of named bindings: ``SomiglianaNamedBindingAPI:<name>`` in a
#: prim's ``apiSchemas``, its properties those of SomiglianaBindingAPI in the
#: ``somigliana:<name>:`` namespace (docs/schema.md).
NAMED_SCHEMA_NAME = "SomiglianaNamedBindingAPI"


def _reserved_names() -> frozenset:
    """Names a binding may not take: the first name of every somigliana:* property of the
    schema (``cage``, ``compressed``, ...), which the named properties would mimic."""
    names = [CAGE, *BIND_DATA, *COMPRESSED_DATA, *NESTED_DATA, *OPTIONAL_BIND_DATA,
             *PARAMETERS_BY_ATTRIBUTE]
    return frozenset(n.split(":")[1] for n in names)


def check_binding_name(name) -> str | None:
    """``name`` when it can name a binding (None: the unnamed binding), else
    :class:`usd_somigliana.util.checks.ParameterError` naming ``name``: an identifier
    (letters, digits, underscores, not starting with a digit) that is not the first name of
    a somigliana:* property (``cage``, ``compressed``, ...)."""
    if name is None:
        return None
    if not isinstance(name, str) or not Sdf.Path.IsValidIdentifier(name):
        raise ParameterError("name", f"must be an identifier (letters, digits and "
                                     f"underscores, not starting with a digit); got {name!r}")
    if name in _reserved_names():
        raise ParameterError("name", f"{name!r} is the name of a somigliana: property; "
                                     f"choose another binding name")
    return name


def property_name(attribute: str, name: str | None) -> str:
    """The property that binding ``name`` (None: the unnamed one) stores in place of the
    unnamed binding's ``attribute`` (``somigliana:cage`` -> ``somigliana:face:cage``);
    other names (primvars, points) are the prim's own and stay."""
    prefix = NAMESPACE + ":"
    if name is None or not attribute.startswith(prefix):
        return attribute
    return f"{prefix}{name}:{attribute[len(prefix):]}"


class BindingView:
    """One binding of a prim, read through the unnamed binding's property names.

    ``GetAttribute``, ``GetRelationship`` and ``HasAttribute`` take the names of
    SomiglianaBindingAPI (``somigliana:cage``) and answer for the binding ``name``'s
    properties (``somigliana:<name>:cage``); everything else is the prim's. The readers
    and checkers take a view where they take a prim; what goes to USD's own API goes as
    :attr:`prim` (:func:`usd_prim`).
    """

    __slots__ = ("name", "prim")

    def __init__(self, prim, name: str):
        self.prim, self.name = prim, name

    @property
    def schema(self) -> str:
        """The applied schema token, ``SomiglianaNamedBindingAPI:<name>``."""
        return f"{NAMED_SCHEMA_NAME}:{self.name}"

    def GetAttribute(self, attribute):
        return self.prim.GetAttribute(property_name(attribute, self.name))

    def GetRelationship(self, relationship):
        return self.prim.GetRelationship(property_name(relationship, self.name))

    def HasAttribute(self, attribute):
        return self.prim.HasAttribute(property_name(attribute, self.name))

    def __getattr__(self, attribute):
        return getattr(self.prim, attribute)

    def __bool__(self) -> bool:
        return bool(self.prim)

    def __repr__(self) -> str:
        return f"BindingView({self.prim.GetPath()}, {self.name!r})"


def binding_view(prim, name: str | None = None):
    """A :class:`BindingView` of the prim's binding ``name``; with None, ``prim`` itself
    (a prim: its unnamed binding; a view stays the view)."""
    return prim if name is None else BindingView(usd_prim(prim), name)


def usd_prim(prim):
    """The Usd.Prim of a prim or of a :class:`BindingView`."""
    return prim.prim if isinstance(prim, BindingView) else prim


def view_name(prim) -> str | None:
    """The binding a prim or a :class:`BindingView` reads: None (the unnamed one) or the
    view's name."""
    return prim.name if isinstance(prim, BindingView) else None


def binding_names(prim) -> list:
    """The bindings a prim has applied: None for the unnamed SomiglianaBindingAPI first,
    then the instance name of each SomiglianaNamedBindingAPI in ``apiSchemas`` order."""
    unnamed, named = [], []
    for token in usd_prim(prim).GetPrimTypeInfo().GetAppliedAPISchemas():
        if token == SCHEMA_NAME:
            unnamed = [None]
        elif token.startswith(NAMED_SCHEMA_NAME + ":"):
            named.append(token[len(NAMED_SCHEMA_NAME) + 1:])
    return unnamed + list(dict.fromkeys(named))


def has_binding(prim) -> bool:
    """True when the prim has any binding applied, unnamed or named."""
    return bool(binding_names(prim))


def binding_label(path, name: str | None) -> str:
    """How messages name one binding: the prim path, with ``[name]`` for a named one."""
    return str(path) if name is None else f"{path} [binding {name}]"
