"""usd_somigliana.resources: the codeless USD schema of usd_somigliana.

This folder is ``schemas/`` in the source tree and is installed as the package
``usd_somigliana.resources``: ``schema.usda`` (the source), ``generatedSchema.usda`` and
``plugInfo.json`` (both written by ``python -m pxr.Usd.usdGenSchema schemas/schema.usda
schemas/``). Use :func:`usd_somigliana.schema_plugin_path` to find it; nothing here imports pxr.
"""
