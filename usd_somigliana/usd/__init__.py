"""usd_somigliana.usd: the SomiglianaBindingAPI schema and binding read/write on USD stages.

Importing this package registers the codeless schema plugin (see
:func:`usd_somigliana.schema_plugin_path`) with USD. Do it before the first stage is opened:
USD reads plugins into its schema registry only once per process. If that already happened
and the schema is missing, the import warns (:class:`SchemaRegistrationWarning`) and
:func:`bind` raises :class:`SchemaRegistrationError`; reading existing bindings still works.
This is the only part of usd_somigliana that imports pxr.
"""

import warnings

from ._registration import (
    PLUGIN_NAME,
    SCHEMA_NAME,
    SchemaRegistrationError,
    SchemaRegistrationWarning,
    register_schema,
    schema_is_registered,
)

try:
    register_schema()
except SchemaRegistrationError as _exc:
    warnings.warn(str(_exc), SchemaRegistrationWarning, stacklevel=2)

from .author import BindResult, bind, resolve_bind_time
from .cage_check import check_cage, named_cages
from .cage_repair import make_cage_file, repair_cage_file
from .evaluate import (
    DeformReport,
    binding_fingerprint,
    deform_stage,
    plan_deform,
    prim_fingerprint,
)
from .files import BoundPrims, StitchReport, bind_file, deform_file, stitch_files
from .frames import parse_frames, velocity_neighbours
from .inspection import (
    INSPECT_PRIMVAR,
    Inspection,
    inspect_error,
    inspect_face_influence,
    inspect_file,
    inspect_influence,
    inspect_outside,
    inspect_stretch,
)
from .preview import LivePreview, check_lines
from .read import (
    BindingInfo,
    BindingParameters,
    binding_summary,
    bound_prims,
    read_binding,
    read_binding_info,
    read_parameters,
)
from .schema import (
    COORDINATE_KINDS,
    FORMAT_VERSION,
    NAMED_SCHEMA_NAME,
    PARAMETER_FALLBACKS,
    binding_names,
    check_binding_name,
    property_name,
)
from .stage_geometry import cage_triangles, topology_hash, world_points, world_transform
from .status import Problem, binding_status

__all__ = [
    "COORDINATE_KINDS",
    "FORMAT_VERSION",
    "INSPECT_PRIMVAR",
    "NAMED_SCHEMA_NAME",
    "PARAMETER_FALLBACKS",
    "PLUGIN_NAME",
    "SCHEMA_NAME",
    "BindResult",
    "BindingInfo",
    "BindingParameters",
    "BoundPrims",
    "DeformReport",
    "Inspection",
    "LivePreview",
    "Problem",
    "SchemaRegistrationError",
    "SchemaRegistrationWarning",
    "StitchReport",
    "bind",
    "bind_file",
    "binding_fingerprint",
    "binding_names",
    "binding_status",
    "binding_summary",
    "bound_prims",
    "cage_triangles",
    "check_binding_name",
    "check_cage",
    "check_lines",
    "deform_file",
    "deform_stage",
    "inspect_error",
    "inspect_face_influence",
    "inspect_file",
    "inspect_influence",
    "inspect_outside",
    "inspect_stretch",
    "make_cage_file",
    "named_cages",
    "parse_frames",
    "plan_deform",
    "prim_fingerprint",
    "property_name",
    "read_binding",
    "read_binding_info",
    "read_parameters",
    "register_schema",
    "repair_cage_file",
    "resolve_bind_time",
    "schema_is_registered",
    "stitch_files",
    "topology_hash",
    "velocity_neighbours",
    "world_points",
    "world_transform",
]
