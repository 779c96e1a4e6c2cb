"""Registration of the codeless SomiglianaBindingAPI schema with USD's plugin system.

USD builds its schema registry once per process, the first time it is needed (opening a
stage with a typed prim is enough). A plugin registered after that is known to ``Plug`` but
its schema never reaches the registry, and ``ApplyAPI`` fails for the rest of the process.
So the plugin is registered when :mod:`usd_somigliana.usd` is imported, and the outcome is
checked at once; hosts that start USD before our code runs set ``PXR_PLUGINPATH_NAME`` to
:func:`usd_somigliana.schema_plugin_path` instead.
"""

from __future__ import annotations

import threading

from pxr import Plug, Usd

from ..util.plugin_path import schema_plugin_path

__all__ = [
    "PLUGIN_NAME",
    "SCHEMA_NAME",
    "SchemaRegistrationError",
    "SchemaRegistrationWarning",
    "register_schema",
    "require_schema",
    "schema_is_registered",
]

#: The schema's identifier (prim ``apiSchemas`` entry).
SCHEMA_NAME = "SomiglianaBindingAPI"
#: The plugin's name in plugInfo.json.
PLUGIN_NAME = "usdSomigliana"
#: A property every correct registration has (a plugInfo.json with unresolved
#: ``@PLUG_INFO_*@`` placeholders registers the type with no properties at all).
_PROBE_PROPERTY = "somigliana:cage"

_lock = threading.Lock()
_error: str | None = None
_done = False


class SchemaRegistrationError(RuntimeError):
    """The SomiglianaBindingAPI schema is not available in this process."""


class SchemaRegistrationWarning(RuntimeWarning):
    """Importing usd_somigliana.usd could not make the schema available."""


def _definition():
    return Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(SCHEMA_NAME)


def _diagnose(folder: str) -> str | None:
    """None when the schema is usable, else why not."""
    definition = _definition()
    if definition is None:
        return (f"the USD schema {SCHEMA_NAME} is not registered: USD's schema registry was "
                f"already in use in this process (a stage had been opened) when its plugin "
                f"({folder}) was registered, and USD reads plugins into the registry only "
                f"once. Import usd_somigliana.usd before opening any stage, or set "
                f"PXR_PLUGINPATH_NAME={folder} before the process imports pxr")
    if _PROBE_PROPERTY not in definition.GetPropertyNames():
        return (f"the USD schema {SCHEMA_NAME} is registered without its properties: the "
                f"plugInfo.json in {folder} is broken (unresolved @PLUG_INFO_*@ "
                f"placeholders?); Root and ResourcePath must be \".\"")
    return None


def register_schema() -> None:
    """Register the schema plugin with USD, once per process; safe to call repeatedly.

    If a plugin named ``usdSomigliana`` is already registered (for example through
    ``PXR_PLUGINPATH_NAME`` set by a host application), that one is used and nothing is
    registered again.

    Raises
    ------
    SchemaRegistrationError
        If the schema is still not usable afterwards: USD's schema registry had been built
        before the plugin was registered (the message says to import
        ``usd_somigliana.usd`` first or to set ``PXR_PLUGINPATH_NAME``), or the plugin's
        files are broken. The failure is remembered and raised again on later calls.
    """
    global _done, _error
    with _lock:
        if not _done:
            registry = Plug.Registry()
            folder = schema_plugin_path()
            existing = registry.GetPluginWithName(PLUGIN_NAME)
            if existing is None:
                registry.RegisterPlugins(folder)
            else:
                folder = existing.resourcePath
            _error = _diagnose(folder)
            _done = True
        if _error is not None:
            raise SchemaRegistrationError(_error)


def schema_is_registered() -> bool:
    """True when SomiglianaBindingAPI can be applied in this process (registers if needed)."""
    try:
        register_schema()
    except SchemaRegistrationError:
        return False
    return True


def require_schema() -> None:
    """Register if needed and raise :class:`SchemaRegistrationError` if the schema is missing."""
    register_schema()
