"""The two tables (evaluation parameters, coordinate kinds) against every layer that reads them.

Each entry is defined once (usd_somigliana/parameters.py, usd_somigliana/kinds.py); these
tests check that the numpy API, the USD schema, the USD reader and writer, the status
checkers and the command line agree with the table, and that errors carry the parameter.
"""

from __future__ import annotations

import numpy as np
import pytest
import tolerances as tol
from cages import CAGES_3D, POLYGONS_2D, inside_points_3d
from numpy.testing import assert_allclose, assert_array_equal
from pxr import Sdf, Usd, UsdGeom

import usd_somigliana as us
import usd_somigliana.usd as su
from usd_somigliana.binding.objects import SomiglianaBinding
from usd_somigliana.cli import build_parser
from usd_somigliana.kinds import KIND_NAMES, KINDS, kind, kind_of
from usd_somigliana.parameters import DEFORM_PARAMETERS, OVERRIDABLE, PARAMETERS
from usd_somigliana.usd.schema import PARAMETERS_BY_ATTRIBUTE, value_type
from usd_somigliana.usd.status import CHECKERS, PROBLEM_KINDS

# --- the parameter table -----------------------------------------------------------------

@pytest.mark.parametrize("entry", PARAMETERS, ids=lambda p: p.name)
def test_every_fallback_is_valid_in_both_vocabularies(entry):
    assert entry.check(entry.fallback) == entry.fallback
    assert entry.usd_problem(entry.usd_fallback) is None
    assert entry.from_usd(entry.usd_fallback) == entry.fallback
    if entry.value == "choice":
        for python, token in entry.choices:
            assert entry.to_usd(python) == token and entry.from_usd(token) == python
        assert entry.usd_problem("no such token") is not None


@pytest.mark.parametrize("entry", [p for p in PARAMETERS if p.value == "real"],
                         ids=lambda p: p.name)
def test_real_parameters_refuse_the_same_values_everywhere(entry):
    lo, hi, lo_open, hi_open = entry.interval
    outside = [np.nan, lo - 1.0] + ([hi + 1.0] if np.isfinite(hi) else [np.inf])
    if lo_open:
        outside.append(lo)
    if hi_open and np.isfinite(hi):
        outside.append(hi)
    for value in outside:
        with pytest.raises(us.ParameterError, match=f"^{entry.name} must be") as info:
            entry.check(value)
        assert info.value.parameter == entry.name
        assert entry.usd_problem(value) is not None
    with pytest.raises(us.ParameterError, match="must be a number"):
        entry.check("0.3")


def test_the_schema_declares_every_parameter_of_the_table():
    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(su.SCHEMA_NAME)
    names = {n for n in definition.GetPropertyNames() if n in PARAMETERS_BY_ATTRIBUTE}
    assert names == set(PARAMETERS_BY_ATTRIBUTE)
    for name, entry in PARAMETERS_BY_ATTRIBUTE.items():
        spec = definition.GetAttributeDefinition(name)
        assert spec.GetTypeName() == value_type(entry), name
        assert (spec.GetVariability() == Sdf.VariabilityUniform) == entry.uniform, name
        if entry.tokens:
            assert list(spec.GetMetadata("allowedTokens") or []) == list(entry.tokens)
    kinds = definition.GetAttributeDefinition("somigliana:coordinates")
    assert list(kinds.GetMetadata("allowedTokens")) == list(KIND_NAMES)


def test_binding_parameters_has_one_field_per_entry_and_converts_for_deform():
    stage = Usd.Stage.CreateInMemory()
    prim = UsdGeom.Points.Define(stage, "/P").GetPrim()
    prim.AddAppliedSchema(su.SCHEMA_NAME)
    prim.CreateAttribute("somigliana:bulgeType", Sdf.ValueTypeNames.Token).Set("sweptVolume")
    params = su.read_parameters(prim)
    assert [f for f in params.__dataclass_fields__] == [p.name for p in PARAMETERS]
    assert params.bulge_type == "sweptVolume"                # USD tokens, as stored
    kwargs = params.deform_arguments(kind("somigliana"))
    assert kwargs["bulge_type"] == "swept_volume"            # deform's vocabulary
    assert list(kwargs) == [p.name for p in DEFORM_PARAMETERS]
    assert params.deform_arguments(kind("green")) == {}
    for entry in DEFORM_PARAMETERS:                          # every keyword exists on deform
        assert entry.name in us.deform.__code__.co_varnames


def test_command_line_options_come_from_the_table():
    parser = build_parser()
    for command in ("bind", "deform"):
        sub = parser._subparsers._group_actions[0].choices[command]
        flags = {a.option_strings[0]: a for a in sub._actions if a.option_strings}
        for entry in OVERRIDABLE:
            action = flags[entry.flag]
            assert action.dest == entry.name and entry.range_text in action.help
    args = parser.parse_args(["deform", "x.usda", "--frames", "1", "-o", "y.usdc",
                              "--bulge", "2"])
    assert args.bulge == 2.0 and args.poisson_ratio is None


# --- the kind table ----------------------------------------------------------------------

#: The public coordinate functions of each kind (3D, 2D).
COORDINATES = {
    "somigliana": (us.somigliana_coordinates, us.somigliana_coordinates_2d),
    "green": (us.green_coordinates, us.green_coordinates_2d),
    "meanValue": (us.mean_value_coordinates, us.mean_value_coordinates_2d),
}


def test_every_kind_has_public_coordinate_functions():
    assert sorted(COORDINATES) == sorted(k.name for k in KINDS)


@pytest.mark.parametrize("entry", KINDS, ids=lambda k: k.name)
@pytest.mark.parametrize("dim", [3, 2])
def test_each_kind_stores_the_fields_the_table_says(entry, dim):
    if dim == 3:
        v, f = CAGES_3D["cube"]()
        pts = inside_points_3d(v, f, 5, np.random.default_rng(0))
        binding = COORDINATES[entry.name][0](v, f, pts)
    else:
        poly = POLYGONS_2D["square"]()
        binding = COORDINATES[entry.name][1](poly, [[0.3, 0.4], [0.6, 0.5]])
    assert kind_of(binding) is entry and binding.kind == entry.name
    vertex, face = binding.fields()
    n, V, F = binding.n_points, binding.cage.n_vertices, binding.cage.n_faces
    nv, nf = entry.field_counts(dim)
    assert vertex.shape == (n, V, nv) and face.shape == (n, F, nf)
    # The stored layout comes back as the same binding, in either precision.
    again = entry.binding.from_fields(binding.cage, binding.points, vertex, face,
                                      dtype=np.float32)
    assert again.dtype == np.float32
    assert_allclose(again.fields()[0], vertex, rtol=tol.FLOAT32_STORAGE)
    both = entry.binding.concatenate([binding, binding])
    assert_array_equal(both.fields()[0], np.concatenate([vertex, vertex]))
    assert both.n_points == 2 * n


def test_unknown_kinds_and_bindings_are_refused_naming_the_parameter():
    with pytest.raises(us.ParameterError, match="coordinates must be one of") as info:
        kind("harmonic")
    assert info.value.parameter == "coordinates"
    assert ", ".join(KIND_NAMES) in str(info.value)
    with pytest.raises(us.ParameterError, match="binding must be a") as info:
        us.deform(object(), np.zeros((4, 3)))
    assert info.value.parameter == "binding"


def test_deform_follows_the_bindings_precision():
    """numpy's convention: a float64 binding is evaluated in float64 (exactly what
    dtype=np.float64 gives), a float32 binding in float32; dtype= still overrides."""
    v, f = CAGES_3D["cube"]()
    pts = inside_points_3d(v, f, 20, np.random.default_rng(1))
    moved = v * [1.2, 0.9, 1.0] + [0.1, 0.0, -0.2]
    b64 = us.somigliana_coordinates(v, f, pts)
    b32 = us.somigliana_coordinates(v, f, pts, dtype=np.float32)
    kw = {"poisson_ratio": 0.3, "bulge": 1.0, "blend": 0.5}
    assert_array_equal(us.deform(b64, moved, **kw), us.deform(b64, moved, dtype=np.float64, **kw))
    assert_array_equal(us.deform(b32, moved, **kw), us.deform(b32, moved, dtype=np.float32, **kw))
    exact = us.deform(b64, moved, **kw)
    f32 = us.deform(b64, moved, dtype=np.float32, **kw)
    size = b64.cage.size
    assert np.abs(f32 - exact).max() > 0.0                   # the override really applies
    assert_allclose(f32, exact, rtol=0, atol=tol.FLOAT32_EVAL * size)
    # The rest pose comes back to float64 round-off by default.
    assert_allclose(us.deform(b64, v, **kw), pts, rtol=0, atol=tol.FLOAT64_EVAL * size)


# --- problem kinds -----------------------------------------------------------------------

def test_each_problem_kind_has_one_checker_and_a_description():
    kinds = [c.kind for c in CHECKERS]
    assert len(set(kinds)) == len(kinds)
    assert set(PROBLEM_KINDS) == set(kinds) | {"InvalidBinding"}
    assert all(PROBLEM_KINDS[k] for k in PROBLEM_KINDS)


def test_usd_errors_name_the_parameter():
    stage = Usd.Stage.CreateInMemory()
    with pytest.raises(us.ParameterError) as info:
        su.bind(stage, "/Cage", [])
    assert info.value.parameter == "mesh_paths"
    with pytest.raises(us.ParameterError) as info:
        su.deform_stage(stage, "1:2", Sdf.Layer.CreateAnonymous(), prims=["/Nowhere"])
    assert info.value.parameter == "prims" and info.value.renamed("--mask").startswith(
        "--mask: /Nowhere")
    with pytest.raises(us.ParameterError) as info:
        su.deform_stage(stage, "1:2", Sdf.Layer.CreateAnonymous(), prims=["/P"],
                        poisson_ratio=0.5)
    assert info.value.parameter == "poisson_ratio"


def test_a_binding_kept_as_two_arrays_deforms_like_one_array():
    """Files store the vertex and face fields as two arrays; a binding read that way is
    evaluated on both without an (N, B) copy, and gives what the one-array binding gives."""
    v, f = CAGES_3D["icosphere"]()
    pts = inside_points_3d(v, f, 30, np.random.default_rng(2))
    one = us.somigliana_coordinates(v, f, pts)
    two = SomiglianaBinding.from_fields(one.cage, one.points, one.vertex_data, one.face_data)
    assert two.nbytes == one.nbytes and two.n_columns == one.n_columns
    moved = v * [1.1, 0.9, 1.2]
    for kw in ({"blend": 0.0}, {"blend": 1.0, "bulge": 1.0, "poisson_ratio": 0.3}):
        assert_allclose(us.deform(two, moved, **kw), us.deform(one, moved, **kw), rtol=0,
                        atol=tol.FLOAT64_EVAL * one.cage.size)
    assert_array_equal(two.data, one.data)                    # joined on request
    assert_array_equal(two.vertex_data, one.vertex_data)


def test_bind_and_read_keep_the_stored_arrays_without_copies():
    from cages import cube

    v, f = cube()
    stage = Usd.Stage.CreateInMemory()
    cage = UsdGeom.Mesh.Define(stage, "/Cage")
    cage.CreatePointsAttr(v.tolist())
    cage.CreateFaceVertexCountsAttr([3] * len(f))
    cage.CreateFaceVertexIndicesAttr(f.ravel().tolist())
    UsdGeom.Points.Define(stage, "/Body").CreatePointsAttr([(0.3, 0.4, 0.5), (0.6, 0.5, 0.4)])
    bound = su.bind(stage, "/Cage", "/Body")[Sdf.Path("/Body")]
    read, _ = su.read_binding(stage.GetPrimAtPath("/Body"), dtype=np.float32)
    for binding in (bound, read):
        assert binding.dtype == np.float32
        assert not binding.vertex_rows.flags.writeable        # views of the layer's arrays
        assert not binding.vertex_rows.flags.owndata
    assert_array_equal(read.data, bound.data)
    # the coordinates of the points the layer holds (float32 inputs), rounded once to float32
    exact = us.somigliana_coordinates(bound.cage.points, bound.cage.faces, bound.points)
    assert_allclose(bound.data, exact.data, rtol=tol.FLOAT32_STORAGE, atol=0)


# --- signature defaults against the table -------------------------------------------------

def _package_functions():
    """Every function and method defined in the package's modules (not re-exports)."""
    import importlib
    import inspect
    import pkgutil

    seen = set()
    for info in pkgutil.walk_packages(us.__path__, "usd_somigliana."):
        if info.name.endswith("__main__") or info.name == "usd_somigliana.usdview":
            continue                 # the command line's entry, and usdview's plugin
        module = importlib.import_module(info.name)
        for _, value in inspect.getmembers(module):
            if inspect.isclass(value) and value.__module__ == module.__name__:
                members = [v for _, v in inspect.getmembers(value, inspect.isfunction)]
            elif inspect.isfunction(value) and value.__module__ == module.__name__:
                members = [value]
            else:
                continue
            for fn in members:
                if fn.__module__ == module.__name__ and fn not in seen:
                    seen.add(fn)
                    yield fn


#: Defaults that differ from the table on purpose, with the reason.
DELIBERATE_DEFAULTS = {
    ("usd_somigliana.demo.run_demo", "bulge"): "the demo binds with a visible bulge",
}


def test_every_signature_default_of_a_table_parameter_is_its_fallback():
    import inspect

    names = {p.name: p for p in PARAMETERS}
    checked, wrong = 0, []
    for fn in _package_functions():
        for arg in inspect.signature(fn).parameters.values():
            entry = names.get(arg.name)
            if entry is None or arg.default in (inspect.Parameter.empty, None) or (
                    f"{fn.__module__}.{fn.__qualname__}", arg.name) in DELIBERATE_DEFAULTS:
                continue
            checked += 1
            if arg.default != entry.fallback:
                wrong.append(f"{fn.__module__}.{fn.__qualname__}({arg.name}={arg.default!r}) "
                             f"where the table's fallback is {entry.fallback!r}")
    assert not wrong, "; ".join(wrong)
    assert checked >= 7      # deform's own defaults at least
