"""What an input stage composes: the layers an output must never replace, and the arcs
that do not resolve.

Every command that writes a file opens its input first and asks two questions of the
composed stage before anything is written:

- :func:`refuse_composed_output`: is the output (by any path, symlink or hard link that
  names it) one of the layers the stage composes: the root layer, a sublayer at any depth,
  a referenced or payloaded layer, a value clip or a clip manifest
  (:func:`composed_layer_paths`)? Replacing it would destroy the scene the output was made
  from, and the output would then sublayer itself.
- :func:`require_resolved`: does every sublayer, reference and payload resolve
  (:func:`unresolved_arcs`)? A binding layer moved away from the scene it sublayers by a
  relative path composes no binding at all; that is an error naming the layer that points
  at the missing file and the path it could not find, not "nothing to deform".
"""

from __future__ import annotations

import os

from pxr import Pcp, Usd

__all__ = ["composed_layer_paths", "refuse_composed_output", "require_resolved",
           "unresolved_arcs"]

#: The composition errors of an arc whose target cannot be found: a sublayer or an asset
#: (reference, payload) that does not open, a referenced prim that is not in its layer,
#: and a sublayer that (after a file was replaced) includes itself.
_UNRESOLVED = frozenset({
    Pcp.ErrorType_InvalidSublayerPath,
    Pcp.ErrorType_InvalidAssetPath,
    Pcp.ErrorType_UnresolvedPrimPath,
    Pcp.ErrorType_SublayerCycle,
})


def _file_id(path: str):
    """(device, inode) of an existing file, else None: hard links share it."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_dev, st.st_ino)


def composed_layer_paths(stage: Usd.Stage) -> list[str]:
    """The files of every layer the stage composes, as real paths (symlinks resolved).

    The root layer, the sublayers at any depth, referenced and payloaded layers
    (``GetUsedLayers``), and the value clips and clip manifests that any prim's ``clips``
    metadata names (clip layers open lazily, so ``GetUsedLayers`` lists them only once read).
    Anonymous layers (the session layer) have no file and are left out.

    Parameters
    ----------
    stage : Usd.Stage

    Returns
    -------
    list of str
        Sorted, unique.
    """
    paths = {layer.realPath for layer in stage.GetUsedLayers(includeClipLayers=True)}
    for prim in stage.TraverseAll():
        if not prim.HasAuthoredMetadata("clips"):
            continue
        api = Usd.ClipsAPI(prim)
        for name, clip_set in (prim.GetMetadata("clips") or {}).items():
            manifest = clip_set.get("manifestAssetPath")
            if manifest is not None:
                paths.add(manifest.resolvedPath)
            paths.update(a.resolvedPath for a in clip_set.get("assetPaths", ()))
            paths.update(a.resolvedPath for a in api.ComputeClipAssetPaths(name))
    return sorted(os.path.realpath(p) for p in paths if p)


def refuse_composed_output(stage: Usd.Stage, output, *, role: str = "output",
                           source: str | None = None) -> None:
    """Refuse an output path that names a layer of the stage's composition.

    Parameters
    ----------
    stage : Usd.Stage
        The input stage, open.
    output : str or os.PathLike
        The file about to be written (it need not exist); a symlink is followed, and an
        existing file is compared by device and inode too (hard links).
    role : str, default "output"
        What the path is, for the message (``"output"``, ``"clip manifest"``).
    source : str, optional
        The input's path, for the message (default: the stage's root layer).

    Raises
    ------
    ValueError
        ``output /x/scene.usda is a layer that /x/bind.usdc composes: ...``.
    """
    target = os.path.realpath(os.fspath(output))
    target_id = _file_id(target)
    for path in composed_layer_paths(stage):
        if path == target or (target_id is not None and _file_id(path) == target_id):
            given = os.path.abspath(os.fspath(output))
            root = source or stage.GetRootLayer().realPath
            which = "the input itself" if path == os.path.realpath(root) else \
                f"a layer that {root} composes"
            alias = "" if given == path else f" (that is {path})"
            raise ValueError(f"{role} {given}{alias} is {which}: writing it would replace "
                             f"what the output is made from; write to another file")


def refuse_composed_folder(stage: Usd.Stage, folder, *, role: str) -> None:
    """Refuse a folder of outputs (a farm run's chunk folder) that holds a layer of the
    stage's composition: ValueError naming the folder and the layer."""
    root = os.path.realpath(os.fspath(folder))
    for path in composed_layer_paths(stage):
        if os.path.commonpath([root, path]) == root:
            raise ValueError(f"{role} {os.path.abspath(os.fspath(folder))} holds {path}, a "
                             f"layer that {stage.GetRootLayer().realPath} composes: its "
                             f"files would be replaced; write to another output")


def unresolved_arcs(stage: Usd.Stage) -> list[str]:
    """The sublayers, references and payloads of the stage that do not resolve.

    Returns
    -------
    list of str
        One message per composition error of that kind, as USD words it (it names the
        layer that holds the arc and the path it could not find).
    """
    found = []
    for error in stage.GetCompositionErrors():
        if error.errorType in _UNRESOLVED:
            text = " ".join(str(error).split())
            text = text.removesuffix("; skipping.").rstrip(".")
            if text not in found:
                found.append(text)
    return found


def require_resolved(stage: Usd.Stage, source: str) -> None:
    """Raise when a sublayer, reference or payload of the stage does not resolve.

    Parameters
    ----------
    stage : Usd.Stage
    source : str
        The input file the stage was opened from (named in the message).

    Raises
    ------
    ValueError
        ``input /x/bind.usdc does not compose: Could not load sublayer @/y/scene.usda@ of
        layer @bind.usdc@ (a layer refers to its sublayers relative to its own folder: move
        it back beside them, or fix the path)``; further errors are counted.
    """
    problems = unresolved_arcs(stage)
    if not problems:
        return
    more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
    raise ValueError(f"input {source} does not compose: {problems[0]}{more}; relative "
                     f"paths are relative to the folder of the layer that holds them: keep "
                     f"the files together, or fix the path")
