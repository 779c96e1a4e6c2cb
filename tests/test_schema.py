"""The codeless SomiglianaBindingAPI schema: its files, registration and packaging."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from pxr import Sdf, Usd, UsdGeom

import usd_somigliana
import usd_somigliana.usd as su
from usd_somigliana.usd.schema import NAMED_SCHEMA_NAME
from usd_somigliana.util.checks import ParameterError

REPO = Path(__file__).resolve().parents[1]
SCHEMAS = REPO / "schemas"
# The folder that holds the usd_somigliana in use (a checkout or site-packages), for
# subprocesses that must import the same code.
IMPORT_ROOT = str(Path(usd_somigliana.__file__).resolve().parents[1])

U, V = Sdf.VariabilityUniform, Sdf.VariabilityVarying
T = Sdf.ValueTypeNames

#: The property set of the brief: name -> (type, variability, fallback or None, allowed tokens).
EXPECTED = {
    "somigliana:formatVersion": (T.Int, U, 1, None),
    "somigliana:coordinates": (T.Token, U, "somigliana", ["somigliana", "green", "meanValue"]),
    "somigliana:bindTime": (T.Double, U, None, None),
    "somigliana:cageRestPoints": (T.Point3fArray, U, None, None),
    "somigliana:cageFaceCount": (T.Int, U, None, None),
    "somigliana:cageTopologyHash": (T.String, U, None, None),
    "somigliana:geomBindTransform": (T.Matrix4d, U, None, None),
    "somigliana:cageBindTransform": (T.Matrix4d, U, None, None),
    "somigliana:restPoints": (T.Point3fArray, U, None, None),
    "somigliana:vertexCoordinates": (T.FloatArray, U, None, None),
    "somigliana:vertexCoordinatesShape": (T.IntArray, U, None, None),
    "somigliana:faceCoordinates": (T.FloatArray, U, None, None),
    "somigliana:faceCoordinatesShape": (T.IntArray, U, None, None),
    "somigliana:poissonRatio": (T.Float, V, 0.0, None),
    "somigliana:bulge": (T.Float, V, 0.0, None),
    "somigliana:blend": (T.Float, V, 1.0, None),
    "somigliana:bulgeType": (T.Token, V, "solidAngle", ["solidAngle", "sweptVolume"]),
    "somigliana:forceBalance": (T.Bool, V, True, None),
    "somigliana:faceRotation": (T.Token, U, "polar", ["polar", "firstEdge"]),
    "somigliana:rotationBlend": (T.Token, U, "log", ["log", "cayley"]),
    "somigliana:envelope": (T.Float, V, 1.0, None),
    "somigliana:weightPrimvar": (T.Token, U, "", None),
    "somigliana:mode": (T.Token, U, "replace", ["replace", "additive"]),
    "somigliana:stretchPrimvars": (T.Bool, U, False, None),
    "somigliana:extendedPoints": (T.IntArray, U, None, None),
    "somigliana:extendedFaces": (T.IntArray, U, None, None),
    "somigliana:extendedOffsets": (T.Vector3fArray, U, None, None),
    "somigliana:extendedCategories": (T.IntArray, U, None, None),
    "somigliana:extendedDistances": (T.FloatArray, U, None, None),
    "somigliana:tolerance": (T.Double, U, None, None),
    "somigliana:compressed:rowOrder": (T.IntArray, U, None, None),
    "somigliana:compressed:leafStarts": (T.IntArray, U, None, None),
    "somigliana:compressed:columnOrder": (T.IntArray, U, None, None),
    "somigliana:compressed:groupStarts": (T.IntArray, U, None, None),
    "somigliana:compressed:blockGroups": (T.IntArray, U, None, None),
    "somigliana:compressed:blockRanks": (T.IntArray, U, None, None),
    "somigliana:compressed:leftFactors": (T.FloatArray, U, None, None),
    "somigliana:compressed:rightFactors": (T.FloatArray, U, None, None),
    "somigliana:nested:rowOrder": (T.IntArray, U, None, None),
    "somigliana:nested:nodeRanges": (T.IntArray, U, None, None),
    "somigliana:nested:nodeChildren": (T.IntArray, U, None, None),
    "somigliana:nested:skeletonSizes": (T.IntArray, U, None, None),
    "somigliana:nested:pivots": (T.IntArray, U, None, None),
    "somigliana:nested:coupledStarts": (T.IntArray, U, None, None),
    "somigliana:nested:coupledColumns": (T.IntArray, U, None, None),
    "somigliana:nested:nearStarts": (T.IntArray, U, None, None),
    "somigliana:nested:nearColumns": (T.IntArray, U, None, None),
    "somigliana:nested:interpolationFactors": (T.DoubleArray, U, None, None),
    "somigliana:nested:couplingFactors": (T.FloatArray, U, None, None),
    "somigliana:nested:nearFactors": (T.FloatArray, U, None, None),
}


def _definition():
    return Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(su.SCHEMA_NAME)


def _run(code: str, env_extra: dict | None = None, python: str = sys.executable,
         cwd: str | None = None, pythonpath: str | None = IMPORT_ROOT):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PXR_PLUGINPATH_NAME")}
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    env.update(env_extra or {})
    return subprocess.run([python, "-c", textwrap.dedent(code)], check=False,
                          capture_output=True, text=True, env=env, cwd=cwd, timeout=600)


# --- the files --------------------------------------------------------------------------

def test_generated_files_are_in_sync_with_schema_usda():
    pytest.importorskip("jinja2")
    out = subprocess.run([sys.executable, "-m", "pxr.Usd.usdGenSchema", "--validate", "-q",
                          str(SCHEMAS / "schema.usda"), str(SCHEMAS)],
                         check=False, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr


def test_plug_info_has_no_placeholders_and_keeps_identifier_and_alias():
    text = (SCHEMAS / "plugInfo.json").read_text()
    assert "@PLUG_INFO" not in text
    # plugInfo.json allows '#' comments, which json does not.
    info = json.loads("\n".join(ln for ln in text.splitlines() if not ln.lstrip().startswith("#")))
    plugins = {p["Name"]: p for p in info["Plugins"]}
    assert sorted(plugins) == sorted([su.PLUGIN_NAME, "usd_somigliana.usdview"])
    plugin = plugins[su.PLUGIN_NAME]
    assert (plugin["Root"], plugin["ResourcePath"], plugin["LibraryPath"]) == (".", ".", "")
    assert plugin["Name"] == su.PLUGIN_NAME
    types = {t["schemaIdentifier"]: t for t in plugin["Info"]["Types"].values()}
    assert sorted(types) == sorted([su.SCHEMA_NAME, NAMED_SCHEMA_NAME])
    for identifier, kind in ((su.SCHEMA_NAME, "singleApplyAPI"),
                             (NAMED_SCHEMA_NAME, "multipleApplyAPI")):
        entry = types[identifier]
        assert entry["alias"] == {"UsdSchemaBase": identifier}
        assert entry["schemaKind"] == kind
        assert entry["apiSchemaCanOnlyApplyTo"] == ["PointBased"]
    # the usdview menu: a python plugin that only usdview loads (it needs pxr.Usdviewq)
    viewer = plugins["usd_somigliana.usdview"]
    assert viewer["Type"] == "python"
    (container,) = viewer["Info"]["Types"].items()
    assert container[0] == "usd_somigliana.usdview.SomiglianaPluginContainer"
    assert container[1]["bases"] == ["pxr.Usdviewq.plugin.PluginContainer"]


def test_schema_usda_is_codeless():
    layer = Sdf.Layer.FindOrOpen(str(SCHEMAS / "schema.usda"))
    assert layer.GetPrimAtPath("/GLOBAL").customData["skipCodeGeneration"] is True


# --- registration -----------------------------------------------------------------------

def test_schema_is_registered_as_single_apply_api():
    schema_type = Usd.SchemaRegistry.GetTypeFromSchemaTypeName(su.SCHEMA_NAME)
    assert schema_type != schema_type.Unknown
    assert Usd.SchemaRegistry.GetSchemaKind(schema_type) == Usd.SchemaKind.SingleApplyAPI
    assert Usd.SchemaRegistry.GetAPISchemaCanOnlyApplyToTypeNames(su.SCHEMA_NAME) == \
        ["PointBased"]
    assert _definition() is not None


def test_schema_has_exactly_the_documented_properties():
    definition = _definition()
    assert sorted(definition.GetPropertyNames()) == sorted(list(EXPECTED) + ["somigliana:cage"])
    assert definition.GetPropertyDefinition("somigliana:cage").IsRelationship()
    for name, (type_name, variability, fallback, tokens) in EXPECTED.items():
        attr = definition.GetAttributeDefinition(name)
        assert attr.GetTypeName() == type_name, name
        assert attr.GetVariability() == variability, name
        value = attr.GetFallbackValue()
        if fallback is None:
            assert value is None, name
        elif isinstance(fallback, float):
            assert value == pytest.approx(fallback, rel=1e-7), name
        else:
            assert value == fallback, name
        allowed = attr.GetMetadata("allowedTokens")
        assert (list(allowed) if allowed else None) == tokens, name


def test_every_property_has_a_brief_doc():
    definition = _definition()
    assert len(definition.GetDocumentation()) > 40
    for name in definition.GetPropertyNames():
        doc = definition.GetPropertyDocumentation(name)
        assert len(doc) > 20, name


def test_library_fallbacks_match_the_schema():
    # read_parameters uses PARAMETER_FALLBACKS where a file was opened without the plugin.
    definition = _definition()
    for name, fallback in su.PARAMETER_FALLBACKS.items():
        value = definition.GetAttributeFallbackValue(name)
        if isinstance(fallback, float):
            assert value == pytest.approx(fallback, rel=1e-7), name
        else:
            assert value == fallback, name


@pytest.mark.parametrize("type_name", ["Mesh", "Points", "BasisCurves"])
def test_can_apply_to_point_based_prims(type_name):
    stage = Usd.Stage.CreateInMemory()
    prim = stage.DefinePrim("/P", type_name)
    assert prim.CanApplyAPI(su.SCHEMA_NAME)
    assert prim.ApplyAPI(su.SCHEMA_NAME)
    assert prim.HasAPI(su.SCHEMA_NAME)


@pytest.mark.parametrize("type_name", ["Xform", "Scope", "Camera"])
def test_cannot_apply_to_other_prims(type_name):
    stage = Usd.Stage.CreateInMemory()
    prim = stage.DefinePrim("/P", type_name)
    result = prim.CanApplyAPI(su.SCHEMA_NAME)
    assert not result
    assert "PointBased" in str(result)


def test_fallbacks_resolve_on_an_applied_prim():
    stage = Usd.Stage.CreateInMemory()
    prim = UsdGeom.Mesh.Define(stage, "/M").GetPrim()
    prim.ApplyAPI(su.SCHEMA_NAME)
    for name, (_, _, fallback, _) in EXPECTED.items():
        attr = prim.GetAttribute(name)
        assert attr, name
        assert not attr.HasAuthoredValue(), name
        if fallback is None:
            assert attr.Get() is None, name
        elif isinstance(fallback, float):
            assert attr.Get() == pytest.approx(fallback, rel=1e-7), name
        else:
            assert attr.Get() == fallback, name
    assert prim.GetRelationship("somigliana:cage")


def test_register_schema_is_idempotent():
    from pxr import Plug

    before = len(Plug.Registry().GetAllPlugins())
    for _ in range(3):
        su.register_schema()
    assert len(Plug.Registry().GetAllPlugins()) == before
    assert su.schema_is_registered()


def test_schema_plugin_path_does_not_import_pxr():
    out = _run("""
        import os, sys
        import usd_somigliana
        path = usd_somigliana.schema_plugin_path()
        assert os.path.isfile(os.path.join(path, "plugInfo.json")), path
        assert os.path.isfile(os.path.join(path, "generatedSchema.usda")), path
        assert not any(m == "pxr" or m.startswith("pxr.") for m in sys.modules), "pxr imported"
        print(path)
    """)
    assert out.returncode == 0, out.stderr
    assert Path(out.stdout.strip()).is_dir()


def test_the_plugin_is_searched_where_a_wheel_and_a_checkout_put_it():
    # Whatever folder the finder's module sits in, the first place it looks is the
    # package's own resources/ (the wheel) and the last the checkout's schemas/.
    from usd_somigliana.util import plugin_path

    package = Path(usd_somigliana.__file__).resolve().parent
    searched = list(plugin_path._candidates())
    assert searched[0] == package / "resources"
    assert searched[-1] == package.parent / "schemas"


def test_late_import_warns_and_bind_refuses():
    out = _run("""
        import warnings
        from pxr import Usd, UsdGeom
        stage = Usd.Stage.CreateInMemory()
        UsdGeom.Mesh.Define(stage, "/M")          # builds USD's schema registry
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            import usd_somigliana.usd as su
        (w,) = [c for c in caught if issubclass(c.category, su.SchemaRegistrationWarning)]
        print(w.message)
        try:
            su.bind(stage, "/C", ["/M"])
        except su.SchemaRegistrationError as exc:
            print("bind refused:", exc)
    """)
    assert out.returncode == 0, out.stderr
    assert "Import usd_somigliana.usd before opening any stage" in out.stdout
    assert "PXR_PLUGINPATH_NAME=" in out.stdout
    assert "bind refused:" in out.stdout


def test_plugin_path_variable_serves_hosts_that_start_usd_first():
    out = _run("""
        import warnings
        warnings.simplefilter("error")
        from pxr import Usd, UsdGeom
        stage = Usd.Stage.CreateInMemory()
        prim = UsdGeom.Mesh.Define(stage, "/M").GetPrim()
        assert prim.CanApplyAPI("SomiglianaBindingAPI")
        import usd_somigliana.usd as su           # no second registration, no warning
        assert su.schema_is_registered()
        print("ok")
    """, env_extra={"PXR_PLUGINPATH_NAME": usd_somigliana.schema_plugin_path()})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


# --- packaging --------------------------------------------------------------------------

@pytest.mark.skipif(os.environ.get("USD_SOMIGLIANA_WHEEL_TEST") != "1",
                    reason="set USD_SOMIGLIANA_WHEEL_TEST=1 to build and install the wheel")
def test_wheel_installs_and_registers_the_schema(tmp_path):
    # Build from a copy of what the build reads, so that it leaves nothing (build/,
    # *.egg-info) in the tree and does not copy virtual environments or caches.
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE", "setup.py", "setup.cfg",
                 "MANIFEST.in"):
        if (REPO / name).is_file():
            shutil.copy2(REPO / name, src / name)
    for name in ("usd_somigliana", "schemas"):
        shutil.copytree(REPO / name, src / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    python = str(venv / "bin" / "python")
    install = subprocess.run([python, "-m", "pip", "install", "-q", str(src)],
                             check=False, capture_output=True, text=True, timeout=1800)
    assert install.returncode == 0, install.stdout + install.stderr

    out = _run("""
        import json, os, sys, warnings
        warnings.simplefilter("error")
        import usd_somigliana
        path = usd_somigliana.schema_plugin_path()
        no_pxr = not any(m == "pxr" or m.startswith("pxr.") for m in sys.modules)
        import usd_somigliana.usd as su
        from pxr import Usd, UsdGeom
        stage = Usd.Stage.CreateInMemory()
        mesh = UsdGeom.Mesh.Define(stage, "/M").GetPrim()
        xform = UsdGeom.Xform.Define(stage, "/X").GetPrim()
        mesh.ApplyAPI(su.SCHEMA_NAME)
        print(json.dumps({
            "package": os.path.dirname(usd_somigliana.__file__),
            "plugin_path": path,
            "files": sorted(os.listdir(path)),
            "no_pxr": no_pxr,
            "registered": su.schema_is_registered(),
            "mesh": bool(mesh.CanApplyAPI(su.SCHEMA_NAME)),
            "xform": bool(xform.CanApplyAPI(su.SCHEMA_NAME)),
            "nu": mesh.GetAttribute("somigliana:poissonRatio").Get(),
            "blend": mesh.GetAttribute("somigliana:blend").Get(),
        }))
    """, python=python, cwd=str(tmp_path), pythonpath=None)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    package = Path(got["package"])
    assert venv in package.parents, "imported the checkout instead of the wheel"
    assert Path(got["plugin_path"]) == package / "resources"
    assert {"plugInfo.json", "generatedSchema.usda", "schema.usda"} <= set(got["files"])
    assert got["no_pxr"] and got["registered"] and got["mesh"] and not got["xform"]
    # fallbacks resolve only when the schema is registered (unregistered: None)
    assert got["nu"] == 0.0 and got["blend"] == 1.0
    # The package list in pyproject.toml is explicit: every module of the tree that was
    # built (the copy, not the live tree, which others may be editing) must ship.
    modules = [m.relative_to(src) for m in (src / "usd_somigliana").rglob("*.py")]
    assert Path("usd_somigliana", "usd", "author.py") in modules
    for rel in modules:
        assert (package.parent / rel).is_file(), f"{rel} missing from the wheel"


def test_named_schema_has_every_property_of_the_schema_in_its_instance_namespace():
    """SomiglianaNamedBindingAPI:<name> is SomiglianaBindingAPI with its properties under
    somigliana:<name>: (same types, variability and fallbacks), and nothing else."""
    registry = Usd.SchemaRegistry()
    single = registry.FindAppliedAPIPrimDefinition(su.SCHEMA_NAME)
    assert registry.IsMultipleApplyAPISchema(NAMED_SCHEMA_NAME)
    stage = Usd.Stage.CreateInMemory()
    prim = UsdGeom.Mesh.Define(stage, "/M").GetPrim()
    assert prim.ApplyAPI(NAMED_SCHEMA_NAME, "face")
    named = {n for n in prim.GetPropertyNames() if n.startswith("somigliana:face:")}
    expected = {su.property_name(n, "face") for n in single.GetPropertyNames()}
    assert named == expected
    for name in single.GetPropertyNames():
        theirs = single.GetAttributeDefinition(name)
        if theirs:
            ours = prim.GetAttribute(su.property_name(name, "face"))
            assert ours.GetTypeName() == theirs.GetTypeName(), name
            assert ours.GetVariability() == theirs.GetVariability(), name
            assert ours.Get() == theirs.GetFallbackValue(), name
        else:
            assert prim.GetRelationship(su.property_name(name, "face")), name
    # a name the schema's properties would be mistaken for is refused
    assert not Usd.SchemaRegistry.IsAllowedAPISchemaInstanceName(NAMED_SCHEMA_NAME, "cage")
    for bad in ("cage", "compressed", "1face", "a:b", ""):
        with pytest.raises(ParameterError, match="name"):
            su.check_binding_name(bad)
