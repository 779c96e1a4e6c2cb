"""Value clips: one layer that reads the frame chunks of a farm bake as one animation.

A bake split into frame chunks writes one layer per chunk (each holding the time samples of
its frames). Time samples do not merge across layers, so the chunks are joined with value
clips (docs/usd.md): the stitching layer authors, on every deformed prim that has no
deformed ancestor (a *clip root*), a clip set naming the chunk layers, the frame each one
becomes active at and an identity time mapping, plus a manifest layer declaring the
attributes the clips animate. USD interpolates across the boundary of two clips like
within one, so sub-frame reads between chunks equal those of a single bake, and it holds
the first and last clip's end samples outside them, as a single layer holds its samples.

The clips carry only time samples; the attribute specs without samples (types, metadata,
the value blocks of normals that cannot be recomputed) are copied from a chunk into the
stitching layer itself (:func:`copy_specs`). Sdf only.
"""

from __future__ import annotations

from pxr import Gf, Sdf, Usd, Vt

__all__ = ["CLIP_SET", "author_clips", "clip_roots", "copy_specs", "manifest_layer"]

#: The clip set the stitching layer authors (listed first in ``clipSets``, so that it is the
#: strongest clip set of the prim).
CLIP_SET = "somigliana"

_NOT_COPIED = {"timeSamples", "typeName", "custom", "variability"}


def clip_roots(paths) -> list[Sdf.Path]:
    """The paths that have no ancestor among ``paths``, sorted (where the clip sets go)."""
    paths = sorted({Sdf.Path(str(p)) for p in paths})
    return [p for p in paths if not any(p != q and p.HasPrefix(q) for q in paths)]


def copy_specs(source: Sdf.Layer, target: Sdf.Layer) -> list[Sdf.Path]:
    """Copy the prim and attribute specs of ``source`` into ``target`` without time samples.

    Prims become ``over`` specs (with their type name, when the source gives one);
    attributes keep their type, variability, default (for example a value block) and
    metadata. Returns the prim paths that hold attribute specs.
    """
    holders = []

    def visit(spec: Sdf.PrimSpec) -> None:
        made = Sdf.CreatePrimInLayer(target, spec.path)
        if spec.typeName:
            made.typeName = spec.typeName
        if spec.attributes:
            holders.append(spec.path)
        for attr in spec.attributes:
            copy = target.GetAttributeAtPath(attr.path) or Sdf.AttributeSpec(
                made, attr.name, attr.typeName, attr.variability, attr.custom)
            for key in attr.ListInfoKeys():
                if key not in _NOT_COPIED:
                    copy.SetInfo(key, attr.GetInfo(key))
        for child in spec.nameChildren:
            visit(child)

    with Sdf.ChangeBlock():
        for root in source.rootPrims:
            visit(root)
    return holders


def manifest_layer(chunks: list, roots: list, path: str) -> Sdf.Layer:
    """A new layer at ``path`` declaring the attributes with time samples in ``chunks``
    (``Usd.ClipsAPI.GenerateClipManifestFromLayers``, for every clip root); not saved."""
    layer = Sdf.Layer.CreateNew(path)
    if layer is None:
        raise OSError(f"cannot create the clip manifest {path}")
    for root in roots:
        generated = Usd.ClipsAPI.GenerateClipManifestFromLayers(chunks, root)
        if not generated.GetPrimAtPath(root):
            continue
        parent = root.GetParentPath()
        if parent != Sdf.Path.absoluteRootPath:
            Sdf.CreatePrimInLayer(layer, parent)
        if not Sdf.CopySpec(generated, root, layer, root):
            raise OSError(f"cannot write the clip manifest {path} for {root}")
    return layer


def author_clips(layer: Sdf.Layer, roots: list, asset_paths: list, starts: list,
                 first: float, last: float, manifest: str) -> None:
    """Author the clip set :data:`CLIP_SET` on every root's ``over`` spec in ``layer``.

    Parameters
    ----------
    asset_paths : list of str
        The chunk layers, as ``layer`` should name them (relative paths), in frame order.
    starts : list of float
        The first frame of each chunk: where it becomes the active clip.
    first, last : float
        The first and last frame of all chunks (the identity clip-time mapping's ends).
    manifest : str
        The manifest layer's asset path.
    """
    clip = {
        "assetPaths": Sdf.AssetPathArray([Sdf.AssetPath(p) for p in asset_paths]),
        "active": Vt.Vec2dArray([Gf.Vec2d(float(t), i) for i, t in enumerate(starts)]),
        "times": Vt.Vec2dArray([Gf.Vec2d(t, t) for t in sorted({float(first), float(last)})]),
        "manifestAssetPath": Sdf.AssetPath(manifest),
    }
    with Sdf.ChangeBlock():
        for root in roots:
            spec = Sdf.CreatePrimInLayer(layer, root)
            clips = dict(spec.GetInfo("clips")) if spec.HasInfo("clips") else {}
            clips[CLIP_SET] = dict(clip, primPath=str(root))
            spec.SetInfo("clips", clips)
            sets = Sdf.StringListOp()
            sets.prependedItems = [CLIP_SET]
            spec.SetInfo("clipSets", sets)
