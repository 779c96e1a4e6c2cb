"""File-level wrappers: bind or deform a USD file into a new layer that sublayers the input.

This module owns the file handling around :func:`usd_somigliana.usd.bind` and
:func:`usd_somigliana.usd.deform_stage`, in the manner of OpenUSD's own tools:

- the input file is only opened, never modified;
- the output is written to a temporary file in the output's folder, with the same
  extension (so the same file format), and moved into place with ``os.replace`` once it is
  complete: a failure never leaves a half-written (or any) file at the output path;
- the output sublayers the input (by a ``./`` relative path when the input lies in the
  output's folder or below it, else by its absolute path), so that it opens on its own, and carries the input's layer metadata (time codes, frames and time codes per
  second, upAxis, metersPerUnit, defaultPrim; ``UsdUtils.CopyLayerMetadata``) and a comment
  saying what generated it.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable
from contextlib import contextmanager

from pxr import Sdf, Tf, Usd, UsdUtils, Vt

from .. import __version__
from ..compression import MIN_RATIO
from ..parameters import OVERRIDABLE
from ..util.atomic import atomic_output
from ..util.checks import ParameterError
from .author import bind
from .clips import author_clips, clip_roots, copy_specs, manifest_layer
from .composition import refuse_composed_folder, refuse_composed_output, require_resolved
from .evaluate import DeformReport, deform_stage
from .specs import save_layer

__all__ = ["CHUNK_DATA", "StitchReport", "bind_file", "check_paths", "chunk_data",
           "deform_file", "open_input", "recorded_chunk_data", "stitch_files"]

#: The key of a deform output's ``customLayerData`` that records what produced it.
CHUNK_DATA = "usdSomigliana"


def recorded_chunk_data(path) -> dict:
    """What a deform output at ``path`` records of its run (``customLayerData[CHUNK_DATA]``,
    read from the layer's metadata only); {} when there is no such file or record."""
    if not os.path.isfile(path):
        return {}
    try:
        layer = Sdf.Layer.OpenAsAnonymous(os.fspath(path), metadataOnly=True)
    except Tf.ErrorException:
        return {}
    return dict(layer.customLayerData.get(CHUNK_DATA) or {}) if layer else {}


def chunk_data(report: DeformReport, input_path: str) -> dict:
    """What a deform output records of its run (``customLayerData[CHUNK_DATA]``)."""
    data = {"fingerprint": report.fingerprint, "bindings": dict(report.bindings),
            "frames": Vt.DoubleArray(report.frames), "input": input_path}
    if report.within is not None:
        data["within"] = Vt.DoubleArray(report.within)
    for key, t in zip(("neighbourBefore", "neighbourAfter"), report.neighbours):
        if t is not None:
            data[key] = float(t)
    return data

_WRITABLE = ("usda", "usdc", "usd")


def _version() -> str:

    return __version__


def check_paths(input_path, output_path) -> tuple[str, str]:
    """Absolute input and output paths, after the checks that need no writing."""
    for name, value in (("input_path", input_path), ("output_path", output_path)):
        if not isinstance(value, (str, os.PathLike)) or not os.fspath(value):
            raise ParameterError(name, f"must be a file path; got {value!r}")
    source = os.path.abspath(os.fspath(input_path))
    target = os.path.abspath(os.fspath(output_path))
    if not os.path.isfile(source):
        raise ValueError(f"input {source} does not exist (or is not a file)")
    ext = os.path.splitext(target)[1].lstrip(".").lower()
    if ext not in _WRITABLE:
        raise ValueError(f"output {target} must end in .usda, .usdc or .usd; got "
                         f"{'.' + ext if ext else 'no extension'} (.usdz packages are not "
                         f"written here: package the result with UsdUtils afterwards)")
    if os.path.exists(target) and os.path.samefile(source, target):
        raise ValueError(f"output {target} is the input file: the input is never modified; "
                         f"write to another file")
    folder = os.path.dirname(target)
    if not os.path.isdir(folder):
        raise ValueError(f"output folder {folder} does not exist (or is not a folder)")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PermissionError(f"output folder {folder} is not writable")
    if os.path.isdir(target):
        raise ValueError(f"output {target} is a folder")
    return source, target


def _sublayer_path(source: str, target: str) -> str:
    """The input as the output layer names it: relative (``./scene.usda``,
    ``./shots/a.usda``) when it lies in the output's folder or below it, so that the folder
    moves as a whole; absolute when it lies elsewhere (``/show/shot.usda``), so that the
    output can be published (copied to another folder) on its own."""
    folder = os.path.dirname(target)
    try:
        inside = os.path.commonpath([folder, source]) == folder
    except ValueError:  # another drive on Windows
        inside = False
    if not inside:
        return source.replace(os.sep, "/")
    return "./" + os.path.relpath(source, folder).replace(os.sep, "/")


@contextmanager
def new_layer(source_layer: Sdf.Layer, source: str, target: str, *, sublayer: bool,
               comment: str):
    """A new layer in a temporary file next to ``target``, moved into place on success.

    Yields the layer (metadata copied, input sublayered, comment stamped); on a clean exit
    saves it and replaces ``target`` with it (:func:`usd_somigliana.util.atomic.atomic_output`);
    on any exception the temporary file is removed.
    """
    with atomic_output(target) as temp:
        try:
            layer = Sdf.Layer.CreateNew(temp)
        except Tf.ErrorException as exc:
            raise OSError(f"cannot create the output layer {temp}: {exc}") from None
        if layer is None:
            raise OSError(f"cannot create the output layer {temp}")
        try:
            UsdUtils.CopyLayerMetadata(source_layer, layer, skipSublayers=True)
            if sublayer:
                layer.subLayerPaths.append(_sublayer_path(source, target))
            layer.comment = comment
            yield layer
            save_layer(layer, "the output layer")
        finally:
            del layer  # release the layer before its file is moved or removed
    stale = Sdf.Layer.Find(target)
    if stale is not None:
        stale.Reload(force=True)  # a copy of the old file open in this process


def open_input(source: str, outputs=(), folders=()) -> Usd.Stage:
    """Open the input stage of a command that writes, after the checks on what it composes.

    Parameters
    ----------
    source : str
        The input file.
    outputs : iterable of (str, str)
        ``(path, role)`` of every file the command will write: none may be a layer the
        stage composes (:func:`usd_somigliana.usd.composition.refuse_composed_output`).
    folders : iterable of (str, str)
        ``(path, role)`` of folders the command writes into (a chunk folder): none may hold
        such a layer.

    Raises
    ------
    ValueError
        The input does not open, a sublayer, reference or payload of it does not resolve
        (the message names the layer and the path), or an output is one of its layers.
    """
    try:
        stage = Usd.Stage.Open(source)
    except Tf.ErrorException as exc:
        raise ValueError(f"cannot open input {source}: {exc}") from None
    if stage is None:
        raise ValueError(f"cannot open input {source}")
    require_resolved(stage, source)
    for path, role in outputs:
        refuse_composed_output(stage, path, role=role, source=source)
    for path, role in folders:
        refuse_composed_folder(stage, path, role=role)
    return stage


def deform_file(input_path, output_path, frames, *, sublayer_input: bool = True, prims=None,
                poisson_ratio: float | None = None, bulge: float | None = None,
                blend: float | None = None, save_every: int | None = 50,
                progress: bool | Callable[[int, int], None] | None = None,
                stretch_primvars: bool | None = None, within=None) -> DeformReport:
    """Deform the bound prims of a USD file at frames into a new override file.

    Parameters
    ----------
    input_path : str or os.PathLike
        The bound scene (for example the output of :func:`bind_file`); never modified.
    output_path : str or os.PathLike
        The file to write (.usda, .usdc or .usd); replaced if it exists, and only once
        complete.
    frames : str or iterable of float
        A frame spec (``"1001:1100x2"``, see :func:`usd_somigliana.usd.parse_frames`) or
        time codes.
    sublayer_input : bool, default True
        Sublayer the input, so that the output opens on its own as the deformed scene.
        False writes only the overrides, for a pipeline that stacks them itself.
    prims : iterable of str or Sdf.Path, optional
        The bound prims to deform (default: all).
    poisson_ratio, bulge, blend : float, optional
        Override the authored values (see :func:`usd_somigliana.usd.deform_stage`).
    save_every : int > 0 or None, default 50
        Save the (crate) output every this many frames, bounding memory on long shots.
    progress : bool or callable(done, total), optional
        As in :func:`usd_somigliana.usd.deform_stage`.
    stretch_primvars : bool, optional
        As in :func:`usd_somigliana.usd.deform_stage`.
    within : str or iterable of float, optional
        The whole range the frames are a chunk of (see
        :func:`usd_somigliana.usd.deform_stage`).

    Returns
    -------
    DeformReport

    Notes
    -----
    The output's ``customLayerData`` records, under ``usdSomigliana``, what
    :func:`usd_somigliana.usd.stitch_files` and farm reruns check: the run's
    ``fingerprint``, the ``bindings`` fingerprint of every prim, the ``frames`` written,
    the ``within`` range when one was given, the neighbours evaluated for the end velocities
    (``neighbourBefore``, ``neighbourAfter``) and the ``input`` it sublayers.

    Raises
    ------
    ValueError
        If the input does not exist or cannot be opened, the output is the input, has an
        unsupported extension, or its folder does not exist; or anything
        :func:`usd_somigliana.usd.deform_stage` refuses. Nothing is left at
        ``output_path`` then (an existing file there is left as it was).
    PermissionError
        If the output folder is not writable.
    OSError
        If the output cannot be created or saved.
    """
    source, target = check_paths(input_path, output_path)
    stage = open_input(source, [(target, "output")])
    comment = f"Generated by usd_somigliana {_version()} (deform): {os.path.basename(source)}"
    with new_layer(stage.GetRootLayer(), source, target, sublayer=sublayer_input,
                    comment=comment) as layer:
        report = deform_stage(stage, frames, layer, prims=prims, poisson_ratio=poisson_ratio,
                              bulge=bulge, blend=blend, save_every=save_every,
                              progress=progress, stretch_primvars=stretch_primvars,
                              within=within)
        layer.customLayerData = dict(layer.customLayerData, **{
            CHUNK_DATA: chunk_data(report, _sublayer_path(source, target))})
        # the parameters are validated by now: describe the run with the values it used
        given = {"poisson_ratio": poisson_ratio, "bulge": bulge, "blend": blend}
        overrides = ", ".join(f"{p.usd_name}={float(given[p.name]):g}" for p in OVERRIDABLE
                              if given[p.name] is not None)
        f = report.frames
        layer.comment = (f"{comment} deformed by its cages at {len(f)} frames from {f[0]:g} "
                         f"to {f[-1]:g}" + (f", overriding {overrides}" if overrides else ""))
    return report


def bind_file(input_path, output_path, cage, meshes, *, time=None,
              coordinates: str = "somigliana", poisson_ratio: float | None = None,
              bulge: float | None = None, blend: float | None = None,
              envelope: float | None = None, weight_primvar: str | None = None,
              mode: str | None = None,
              progress: bool | Callable[[int, int], None] | None = None,
              outside: str = "extend", rows_map=None, tolerance: float | None = None,
              min_ratio: float | None = MIN_RATIO, batches_map=None,
              force: bool = False, on_estimate=None, name: str | None = None,
              layout: str = "auto", subtrees_map=None) -> list:
    """Bind prims of a USD file to a cage, into a new file that sublayers the input.

    Parameters
    ----------
    input_path : str or os.PathLike
        The scene; never modified.
    output_path : str or os.PathLike
        The binding layer to write (.usda, .usdc or .usd; .usdc is much smaller for dense
        bindings); replaced if it exists, and only once complete. It sublayers the input,
        so it opens on its own as the bound scene.
    cage : str or Sdf.Path
        The cage Mesh (see :func:`usd_somigliana.usd.bind`).
    meshes : str, Sdf.Path or iterable of them
        The point-based prims to bind.
    time : float or Usd.TimeCode, optional
        The bind time (default: as :func:`usd_somigliana.usd.bind`).
    coordinates : {"somigliana", "green", "meanValue"}, default "somigliana"
    poisson_ratio, bulge, blend, envelope, weight_primvar, mode : optional
        Authored as the evaluation parameters (see :func:`usd_somigliana.usd.bind`).
    progress : bool or callable(done, total), optional
        As in :func:`usd_somigliana.usd.bind`.
    outside : {"extend", "error"}, default "extend"
        As in :func:`usd_somigliana.usd.bind`.
    rows_map, batches_map, subtrees_map : callable, optional
        As in :func:`usd_somigliana.usd.bind` (a cluster computes the rows, compresses
        them, or builds the nested layout's subtrees).
    tolerance : float in [0, 0.1), optional
        Compressed coordinates within this fraction of the cage's extent, stored as
        formatVersion 2, or 3 with ``layout="nested"`` (see :func:`usd_somigliana.usd.bind`);
        None or 0: dense, exact.
    min_ratio : float >= 1 or None, default 2
        As in :func:`usd_somigliana.usd.bind`: prims that compression would not make this
        many times smaller are stored dense.
    force : bool, default False
        As in :func:`usd_somigliana.usd.bind`: bind even where the estimated peak memory
        exceeds the free memory (``--force``); otherwise such a bind is refused before it
        computes anything, and nothing is left at ``output_path``.
    on_estimate : callable(BindEstimate), optional
        As in :func:`usd_somigliana.usd.bind`.
    name : str, optional
        As in :func:`usd_somigliana.usd.bind`: add or replace the named binding
        (``bind --name``), beside the prims' other bindings.
    layout : {"auto", "nested"}, default "auto"
        As in :func:`usd_somigliana.usd.bind` (``bind --layout``): with ``tolerance``,
        "nested" stores the nested layout of formatVersion 3.

    Returns
    -------
    BoundPrims: list of Sdf.Path
        The bound prims, in the order of ``meshes``, with ``.time`` and ``.notes`` (for
        example the time a time-sampled-only cage was bound at), ``.storage`` and
        ``.estimate`` (as :class:`usd_somigliana.usd.BindResult`).

    Raises
    ------
    ValueError
        As :func:`deform_file` for the paths, and anything :func:`usd_somigliana.usd.bind`
        refuses. Nothing is left at ``output_path`` then.
    PermissionError, OSError
        As :func:`deform_file`.
    """
    source, target = check_paths(input_path, output_path)
    source_stage = open_input(source, [(target, "output")])  # holds the input layer open
    comment = (f"Generated by usd_somigliana {_version()} (bind): {coordinates} coordinates "
               f"of {os.path.basename(source)} with respect to cage {cage}")
    with new_layer(source_stage.GetRootLayer(), source, target, sublayer=True,
                    comment=comment) as layer:
        stage = Usd.Stage.Open(layer)
        try:
            result = bind(stage, cage, meshes,
                          time=Usd.TimeCode.Default() if time is None else time,
                          coordinates=coordinates, layer=layer, poisson_ratio=poisson_ratio,
                          bulge=bulge, blend=blend, envelope=envelope,
                          weight_primvar=weight_primvar, mode=mode, progress=progress,
                          outside=outside,
                          rows_map=rows_map, tolerance=tolerance, min_ratio=min_ratio,
                          batches_map=batches_map, force=force, on_estimate=on_estimate,
                          name=name, layout=layout, subtrees_map=subtrees_map)
        finally:
            del stage
    bound = BoundPrims(result)
    bound.time, bound.notes, bound.storage = result.time, result.notes, result.storage
    bound.estimate = result.estimate
    return bound


class BoundPrims(list):
    """What :func:`bind_file` returns: the bound prim paths, plus :attr:`time` (the time code
    bound at), :attr:`notes`, :attr:`storage` and :attr:`estimate` (as
    :class:`usd_somigliana.usd.BindResult`)."""

    time: Usd.TimeCode
    notes: list
    storage: dict
    estimate: object


class StitchReport:
    """What :func:`stitch_files` wrote: ``output``, ``manifest``, the ``chunks`` in frame
    order, the ``prims`` their clips animate and every ``frame`` they hold."""

    def __init__(self, output, manifest, chunks, prims, frames):
        self.output, self.manifest, self.chunks = output, manifest, chunks
        self.prims, self.frames = prims, frames


def _chunk_record(path: str):
    """(layer, CHUNK_DATA dict, absolute input path) of a deform output; ValueError else."""
    if not os.path.isfile(path):
        raise ValueError(f"chunk {path} does not exist (or is not a file)")
    try:
        layer = Sdf.Layer.FindOrOpen(path)
    except Tf.ErrorException as exc:
        raise ValueError(f"cannot open chunk {path}: {exc}") from None
    if layer is None:
        raise ValueError(f"cannot open chunk {path}")
    data = layer.customLayerData.get(CHUNK_DATA)
    if not data or "fingerprint" not in data or not data.get("frames"):
        raise ValueError(f"chunk {path} was not written by usdsomigliana deform (its "
                         f"customLayerData has no {CHUNK_DATA} record)")
    source = os.path.normpath(os.path.join(os.path.dirname(path), data["input"]))
    return layer, data, source


def stitch_files(chunk_paths, output_path, *, manifest_path=None) -> StitchReport:
    """Stitch deform outputs of frame chunks into one layer that reads as a single bake.

    Parameters
    ----------
    chunk_paths : iterable of str or os.PathLike
        Outputs of :func:`deform_file` (or ``usdsomigliana deform``) of one input and one
        binding, each for its own frames (for example ``--frames 1001:1024 --within
        1001:1240``); in any order.
    output_path : str or os.PathLike
        The stitching layer to write (.usda, .usdc or .usd): it sublayers the input and
        reads every chunk as a value clip of the prims they deform (see
        :mod:`usd_somigliana.usd.clips`); replaced if it exists, only once complete.
    manifest_path : str or os.PathLike, optional
        The clip manifest to write (default: ``STEM.manifest.usda`` next to the output);
        replaced if it is a manifest an earlier stitch wrote, refused if it is another file.

    Returns
    -------
    StitchReport

    Raises
    ------
    ValueError
        Before anything is written: no chunks; a chunk is missing, not a deform output, of
        another input, of another binding (its binding fingerprints differ) or of other
        prims; two chunks share a frame; frames between two chunks (or of the ``within``
        range they were baked in) are in no chunk; two chunks were baked within different
        ranges; the paths are invalid (as :func:`deform_file`); the manifest path is the
        output, the input or a chunk, or an existing file that is not a clip manifest.
    """
    if isinstance(chunk_paths, (str, os.PathLike)):
        chunk_paths = [chunk_paths]
    paths = [os.path.abspath(os.fspath(p)) for p in chunk_paths]
    if not paths:
        raise ParameterError("chunk_paths", "is empty: give at least one chunk")
    if len(set(paths)) != len(paths):
        twice = next(p for p in paths if paths.count(p) > 1)
        raise ParameterError("chunk_paths", f"lists {twice} more than once")
    records = [(p, *_chunk_record(p)) for p in paths]
    first_path, _, first_data, source = records[0]
    source, target = check_paths(source, output_path)
    for path, _, data, src in records[1:]:
        if not (os.path.exists(src) and os.path.samefile(src, source)):
            raise ValueError(f"chunk {path} deforms {src}, chunk {first_path} {source}: "
                             f"stitch the chunks of one input")
        if dict(data["bindings"]) != dict(first_data["bindings"]):
            theirs, ours = dict(data["bindings"]), dict(first_data["bindings"])
            prims = sorted(set(theirs) ^ set(ours)) or sorted(
                p for p in ours if theirs[p] != ours[p])
            raise ValueError(f"chunk {path} was baked from another binding than chunk "
                             f"{first_path} (prim {prims[0]} differs): rebake it from the "
                             f"current binding")
    records.sort(key=lambda r: r[2]["frames"][0])
    within = _common_within(records)
    for (p, _, a, _s), (q, _, b, _t) in itertools.pairwise(records):
        if b["frames"][0] <= a["frames"][-1]:
            raise ValueError(f"chunks {p} and {q} overlap (frames {a['frames'][0]:g} to "
                             f"{a['frames'][-1]:g} and {b['frames'][0]:g} to "
                             f"{b['frames'][-1]:g}): give each frame to one chunk")
        expected = _next_frame(a, b, within)
        if b["frames"][0] > expected + 1e-9:
            raise ValueError(f"no chunk holds the frames between {a['frames'][-1]:g} (the last "
                             f"of {p}) and {b['frames'][0]:g} (the first of {q}): bake them "
                             f"too, or stitch the runs of chunks apart")
    if within is not None:
        held = {float(t) for r in records for t in r[2]["frames"]}
        missing = [t for t in within if t not in held]
        if missing:
            raise ValueError(f"the chunks were baked as parts of frames {within[0]:g} to "
                             f"{within[-1]:g}, but {len(missing)} of those frames are in no "
                             f"chunk (first {missing[0]:g}, last {missing[-1]:g}): bake them "
                             f"too")
    manifest = _manifest_path(manifest_path, target, source, paths)
    for chunk in paths:  # the output's own clips (the chunks) are not the input's layers
        if os.path.realpath(chunk) == os.path.realpath(target) or (
                os.path.exists(target) and os.path.samefile(chunk, target)):
            raise ValueError(f"output {target} is the chunk {chunk}: write to another file")
    input_stage = open_input(source, [(target, "output"), (manifest, "clip manifest")])
    prims = [Sdf.Path(p) for p in first_data["bindings"]]
    roots = clip_roots(prims)
    layers = [r[1] for r in records]
    frames = [float(t) for r in records for t in r[2]["frames"]]
    with atomic_output(manifest) as temp:
        made = manifest_layer(layers, roots, temp)
        made.comment = f"Generated by usd_somigliana {_version()} {_MANIFEST_COMMENT}"
        save_layer(made, "the clip manifest")
        del made
    comment = (f"Generated by usd_somigliana {_version()} (stitch): {len(records)} chunks "
               f"of {os.path.basename(source)} from {frames[0]:g} to {frames[-1]:g}")
    with new_layer(input_stage.GetRootLayer(), source, target, sublayer=True,
                    comment=comment) as layer:
        copy_specs(layers[0], layer)
        author_clips(layer, roots, [_sublayer_path(r[0], target) for r in records],
                     [r[2]["frames"][0] for r in records], frames[0], frames[-1],
                     _sublayer_path(manifest, target))
        layer.customLayerData = {CHUNK_DATA: {
            "bindings": dict(first_data["bindings"]), "frames": Vt.DoubleArray(frames),
            "input": _sublayer_path(source, target),
            "chunks": Vt.StringArray([_sublayer_path(r[0], target) for r in records])}}
    return StitchReport(target, manifest, [r[0] for r in records], prims, frames)



def _common_within(records) -> list | None:
    """The whole range the chunks were baked within (``--within``), or None when none
    says; ValueError when two chunks name different ones."""
    found = None
    for path, _, data, _s in records:
        if "within" not in data:
            continue
        within = [float(t) for t in data["within"]]
        if found is None:
            found = (path, within)
        elif within != found[1]:
            raise ValueError(f"chunk {path} was baked as part of frames {within[0]:g} to "
                             f"{within[-1]:g} ({len(within)} frames), chunk {found[0]} of "
                             f"{found[1][0]:g} to {found[1][-1]:g} ({len(found[1])} frames): "
                             f"their velocities at the ends differ; stitch the chunks of "
                             f"one range")
    return None if found is None else found[1]


def _next_frame(a: dict, b: dict, within: list | None) -> float:
    """The frame after chunk ``a``'s last in the whole range (``within``), or one spacing
    after it (the spacing of ``a``'s last two frames, else ``b``'s first two, else 1)."""
    last = float(a["frames"][-1])
    if within is not None and last in within:
        i = within.index(last)
        return within[i + 1] if i + 1 < len(within) else last
    if len(a["frames"]) > 1:
        step = last - float(a["frames"][-2])
    elif len(b["frames"]) > 1:
        step = float(b["frames"][1]) - float(b["frames"][0])
    else:
        step = 1.0
    return last + step


def _manifest_path(manifest_path, target: str, source: str, chunks: list) -> str:
    """The clip manifest's absolute path: refused when it is the output, the input or a
    chunk, has another extension than USD's, or names an existing file that is not a clip
    manifest written by :func:`stitch_files` (which it would replace)."""
    if manifest_path is None:
        return os.path.splitext(target)[0] + ".manifest.usda"
    if not isinstance(manifest_path, (str, os.PathLike)) or not os.fspath(manifest_path):
        raise ParameterError("manifest_path", f"must be a file path; got {manifest_path!r}")
    path = os.path.abspath(os.fspath(manifest_path))
    ext = os.path.splitext(path)[1].lstrip(".").lower()
    if ext not in _WRITABLE:
        raise ParameterError("manifest_path", f"must end in .usda, .usdc or .usd; got {path}")
    for what, other in [("the output", target), ("the input", source)] + \
            [("a chunk", c) for c in chunks]:
        if path == other or (os.path.exists(path) and os.path.exists(other)
                             and os.path.samefile(path, other)):
            raise ParameterError("manifest_path", f"{path} is {what}; give the manifest a "
                                                  f"file of its own")
    if not os.path.isdir(os.path.dirname(path)):
        raise ValueError(f"manifest folder {os.path.dirname(path)} does not exist")
    if os.path.exists(path):
        try:
            existing = Sdf.Layer.OpenAsAnonymous(path, metadataOnly=True)
        except Tf.ErrorException:
            existing = None
        if existing is None or not existing.comment.endswith(_MANIFEST_COMMENT):
            raise ValueError(f"manifest {path} exists and is not a clip manifest written by "
                             f"stitch: it would be replaced; give another --manifest path")
    return path


_MANIFEST_COMMENT = "(stitch): clip manifest"
