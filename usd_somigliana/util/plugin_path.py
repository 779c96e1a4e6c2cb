"""Where the schema plugin (plugInfo.json and generatedSchema.usda) lives, without pxr.

Hosts that load USD before any Python code of ours runs (Houdini, Maya, Omniverse, usdview)
register plugins from the ``PXR_PLUGINPATH_NAME`` environment variable when pxr starts, so
they need the folder before ``import pxr``. This module finds it and imports nothing of USD.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

__all__ = ["schema_plugin_path"]

_PLUGINFO = "plugInfo.json"


def _candidates():
    package = Path(__file__).resolve().parents[1]        # usd_somigliana/, above util/
    # Installed wheel: schemas/ is shipped as the package usd_somigliana.resources.
    yield package / "resources"
    # Editable installs may map usd_somigliana.resources onto schemas/ with an import hook.
    try:
        spec = importlib.util.find_spec("usd_somigliana.resources")
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.submodule_search_locations:
        for location in spec.submodule_search_locations:
            yield Path(location)
    # Source tree (tests run from a checkout, editable installs): <repo>/schemas.
    yield package.parent / "schemas"


def schema_plugin_path() -> str:
    """The folder holding the schema's ``plugInfo.json``, for ``PXR_PLUGINPATH_NAME``.

    Importing :mod:`usd_somigliana.usd` registers the plugin by itself; this function is
    for hosts that start USD before our code runs and read the variable at start-up::

        PXR_PLUGINPATH_NAME=$(python -c "import usd_somigliana; print(usd_somigliana.schema_plugin_path())")

    Returns
    -------
    str
        Absolute path of the folder that holds ``plugInfo.json`` and ``generatedSchema.usda``
        (``usd_somigliana/resources`` in an installed wheel, ``schemas/`` in a source checkout).

    Raises
    ------
    FileNotFoundError
        If no candidate folder holds ``plugInfo.json`` (a broken installation); the message
        lists the folders that were searched.

    Examples
    --------
    >>> import os
    >>> from usd_somigliana import schema_plugin_path
    >>> os.path.isfile(os.path.join(schema_plugin_path(), "plugInfo.json"))
    True
    """
    searched = []
    for folder in _candidates():
        if (folder / _PLUGINFO).is_file():
            return str(folder)
        searched.append(str(folder))
    raise FileNotFoundError(f"usd_somigliana schema plugin not found: no {_PLUGINFO} in "
                            f"{', '.join(dict.fromkeys(searched))}; reinstall usd_somigliana")
