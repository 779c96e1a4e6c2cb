"""Sdf spec authoring shared by the writers (the bind layer and the baked layer).

The writers author with the Sdf API only (inside ``Sdf.ChangeBlock``, where the Usd API must
not be called; docs/usd.md): these helpers create attribute specs of the right type and
variability and set or block their values.
"""

from __future__ import annotations

from pxr import Sdf

__all__ = ["attribute_spec", "block_value", "save_layer", "set_value"]


def save_layer(layer: Sdf.Layer, what: str = "layer") -> None:
    """``layer.Save()``, raising OSError naming ``what`` and the layer's path when it fails
    (Save reports failure by its result, not by an exception)."""
    if not layer.Save():
        raise OSError(f"could not save {what} {layer.realPath or layer.identifier}")


def attribute_spec(prim_spec: Sdf.PrimSpec, name: str, type_name, uniform: bool):
    """The attribute spec ``name`` of a prim spec with this value type and variability,
    created (or re-created, replacing a property of another type or kind) if needed."""
    spec = prim_spec.attributes.get(name)
    if spec is not None and spec.typeName != type_name:
        prim_spec.RemoveProperty(spec)
        spec = None
    if spec is None:
        other = prim_spec.properties.get(name)
        if other is not None:
            prim_spec.RemoveProperty(other)
        variability = Sdf.VariabilityUniform if uniform else Sdf.VariabilityVarying
        spec = Sdf.AttributeSpec(prim_spec, name, type_name, variability)
    return spec


def set_value(prim_spec: Sdf.PrimSpec, name: str, type_name, uniform: bool, value) -> None:
    """Author ``value`` as the default of an attribute spec, clearing its time samples."""
    spec = attribute_spec(prim_spec, name, type_name, uniform)
    spec.default = value
    if spec.HasInfo("timeSamples"):
        spec.ClearInfo("timeSamples")


def block_value(prim_spec: Sdf.PrimSpec, name: str, type_name) -> None:
    """Author a value block as the default of an attribute spec (which hides weaker time
    samples too), clearing its time samples."""
    set_value(prim_spec, name, type_name, False, Sdf.ValueBlock())
