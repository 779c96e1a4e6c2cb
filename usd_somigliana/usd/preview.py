"""A live preview of bindings on an open stage: deformed points written to its session layer.

What the usdview plugin (:mod:`usd_somigliana.usdview`) does, in plain ``pxr`` and testable
without usdview. :class:`LivePreview` adds two anonymous layers at the top of the stage's
session layer: one for evaluation-parameter overrides (``somigliana:poissonRatio``,
``somigliana:bulge``, ``somigliana:blend``) and, stronger, one for what it shows: the bound
prims' deformed points at a frame (:meth:`LivePreview.update`, the same evaluation as
:func:`usd_somigliana.usd.deform_stage`) or inspection colours (:meth:`LivePreview.show`).
:meth:`LivePreview.stop` takes both layers away, and the stage reads as it did.
"""

from __future__ import annotations

import numpy as np
from pxr import Sdf, Usd

from ..parameters import parameter
from .evaluate import DeformReport, deform_stage
from .inspection import author_inspection
from .read import bound_prims
from .schema import value_type
from .status import binding_status

__all__ = ["PREVIEW_PARAMETERS", "LivePreview", "check_lines"]

#: The evaluation parameters the preview can override, by keyword.
PREVIEW_PARAMETERS = ("poisson_ratio", "bulge", "blend")


class LivePreview:
    """Bound prims of a stage evaluated at the frame asked for, in its session layer.

    Parameters
    ----------
    stage : Usd.Stage
    prims : iterable of str or Sdf.Path, optional
        The bound prims to show (default: every bound prim of the stage).
    """

    def __init__(self, stage: Usd.Stage, prims=None):
        self.stage = stage
        paths = [Sdf.Path(str(p)) for p in prims] if prims is not None else None
        self.prims = paths if paths else [p.GetPath() for p in bound_prims(stage)]
        self.shown = Sdf.Layer.CreateAnonymous("somigliana-preview.usda")
        self.parameters = Sdf.Layer.CreateAnonymous("somigliana-preview-parameters.usda")
        session = stage.GetSessionLayer()
        session.subLayerPaths.insert(0, self.parameters.identifier)
        session.subLayerPaths.insert(0, self.shown.identifier)
        self.frame = None

    def set_parameters(self, **values) -> None:
        """Override ``poisson_ratio``, ``bulge`` and ``blend`` of the previewed prims (None
        removes an override); each value is checked by its parameter table entry."""
        unknown = set(values) - set(PREVIEW_PARAMETERS)
        if unknown:
            raise ValueError(f"the preview overrides {', '.join(PREVIEW_PARAMETERS)}; got "
                             f"{', '.join(sorted(unknown))}")
        with Sdf.ChangeBlock():
            for name, value in values.items():
                entry = parameter(name)
                for path in self.prims:
                    spec = Sdf.CreatePrimInLayer(self.parameters, path)
                    spec.specifier = Sdf.SpecifierOver
                    attr = spec.attributes.get(entry.attribute)
                    if value is None:
                        if attr is not None:
                            spec.RemoveProperty(attr)
                        continue
                    if attr is None:
                        attr = Sdf.AttributeSpec(spec, entry.attribute, value_type(entry))
                    attr.default = entry.to_usd(entry.check(value))

    def update(self, frame) -> DeformReport:
        """Show the previewed prims deformed at ``frame`` (what was shown before goes)."""
        session = self.stage.GetSessionLayer()
        # evaluated without what it showed (an additive prim reads its own points), then
        # shown again at the top
        if self.shown.identifier in session.subLayerPaths:
            session.subLayerPaths.remove(self.shown.identifier)
        self.shown.Clear()
        try:
            report = deform_stage(self.stage, f"{float(frame):g}", self.shown,
                                  prims=self.prims)
        finally:
            session.subLayerPaths.insert(0, self.shown.identifier)
        self.frame = float(frame)
        return report

    def show(self, path, values: np.ndarray, colors: np.ndarray) -> None:
        """Show inspection values and colours on one prim (what was shown before goes)."""
        self.shown.Clear()
        author_inspection(self.shown, Sdf.Path(str(path)), values, colors)
        self.frame = None

    def stop(self) -> None:
        """Take the preview's layers away: the stage reads as it did before the preview."""
        session = self.stage.GetSessionLayer()
        for layer in (self.shown, self.parameters):
            if layer.identifier in session.subLayerPaths:
                session.subLayerPaths.remove(layer.identifier)
            layer.Clear()


def check_lines(stage: Usd.Stage, prims=None) -> list[str]:
    """The problems of the bindings of ``prims`` (default: every bound prim), one line each,
    or one line saying they are fine."""
    paths = [Sdf.Path(str(p)) for p in prims] if prims else [p.GetPath()
                                                              for p in bound_prims(stage)]
    lines = []
    for path in paths:
        prim = stage.GetPrimAtPath(path)
        problems = binding_status(prim) if prim else None
        if problems is None:
            lines.append(f"{path}: no such prim")
        lines += [f"{path}: {p}" for p in problems or []]
    return lines or [f"{len(paths)} binding(s) checked: no problem"]
