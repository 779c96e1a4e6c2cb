"""The coordinate kinds: one table entry each, read by every layer that deals in kinds.

A coordinate kind (Somigliana, Green, mean value) is defined once in :data:`KINDS`: its name
(the ``somigliana:coordinates`` token, the ``--coordinates`` choice and ``binding.kind``), its
binding class, its row kernels, how many numbers it stores per cage vertex and per cage
face, which evaluation parameters of :mod:`usd_somigliana.parameters` it reads,
and how it deforms. :func:`usd_somigliana.deform` dispatches through it, the USD layer binds,
stores, reads and checks through it, and the command line lists it. Adding a kind means
adding its binding class, its functions and one entry here. This module imports nothing of
USD.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from .binding.objects import (
    FACE_FIELDS_2D,
    FACE_FIELDS_3D,
    VERTEX_FIELDS_2D,
    VERTEX_FIELDS_3D,
    GreenBinding,
    MeanValueBinding,
    SomiglianaBinding,
)
from .binding.rows import (
    green_face_terms,
    green_rows,
    mean_value_rows,
    somigliana_face_terms,
    somigliana_rows,
)
from .deformation.evaluation import evaluate_green, evaluate_mean_value, evaluate_somigliana
from .parameters import DEFORM_PARAMETERS, Parameter
from .util.checks import ParameterError

__all__ = ["KINDS", "KIND_NAMES", "CoordinateKind", "kind", "kind_of"]


@dataclass(frozen=True)
class CoordinateKind:
    """One kind of cage coordinates.

    Attributes
    ----------
    name : str
        ``"somigliana"``, ``"green"`` or ``"meanValue"``: the USD token, the command-line
        choice and ``binding.kind``.
    binding : type
        Its binding class (:mod:`usd_somigliana.binding.objects`).
    rows : callable
        The 3D row kernel, ``rows(cage, geometry, points, out)``: the float64 rows in the
        stored layout (for :func:`usd_somigliana.coordinates.coordinate_chunks`).
    face_terms : callable or None
        ``face_terms(cage, geometry, points, faces)``: the per-face terms whose sums are the
        rows (:mod:`usd_somigliana.binding.rows`), from which a compression builds leaves
        out of samples; None for a kind whose rows are not such sums.
    fields_3d, fields_2d : (int, int)
        Numbers stored per (point, cage vertex) and per (point, cage face).
    parameters : tuple of str
        The :func:`usd_somigliana.deform` parameters its deformation reads; the others are
        validated and ignored.
    evaluate : callable
        ``evaluate(binding, frames, *, dtype, product_bytes, **parameters)``: the deformation
        of validated (f, V, d) frames (:mod:`usd_somigliana.deformation.evaluation`).
    doc : str
        One line: what the coordinates are.
    rows_any_dtype : bool
        Whether :attr:`rows` also writes float32 ``out`` directly (computing in float64 and
        rounding as it stores), so that float32 rows need no float64 buffer.
    """

    name: str
    binding: type
    rows: Callable
    face_terms: Callable | None
    fields_3d: tuple[int, int]
    fields_2d: tuple[int, int]
    parameters: tuple[str, ...]
    evaluate: Callable
    doc: str
    rows_any_dtype: bool = False

    def field_counts(self, dim: int = 3) -> tuple[int, int]:
        """(numbers per cage vertex, numbers per cage face) stored in ``dim`` dimensions."""
        return self.fields_3d if dim == 3 else self.fields_2d

    @property
    def deform_parameters(self) -> tuple[Parameter, ...]:
        """The entries of :attr:`parameters` in :mod:`usd_somigliana.parameters`."""
        return tuple(p for p in DEFORM_PARAMETERS if p.name in self.parameters)


#: Every coordinate kind, in the order the command line and the schema list them.
KINDS: tuple[CoordinateKind, ...] = (
    CoordinateKind(
        "somigliana", SomiglianaBinding, somigliana_rows, somigliana_face_terms,
        (len(VERTEX_FIELDS_3D), len(FACE_FIELDS_3D)),
        (len(VERTEX_FIELDS_2D), len(FACE_FIELDS_2D)),
        tuple(p.name for p in DEFORM_PARAMETERS), evaluate_somigliana,
        "Somigliana coordinates: 3x3 matrix weights from linear elasticity "
        "(Chen, de Goes, Desbrun 2023)", rows_any_dtype=True),
    CoordinateKind(
        "green", GreenBinding, green_rows, green_face_terms,
        (1, 1), (1, 1), (),
        evaluate_green,
        "Green coordinates: vertex weights and face-normal weights (Lipman et al. 2008)"),
    CoordinateKind(
        "meanValue", MeanValueBinding, mean_value_rows, None, (1, 0), (1, 0), (), evaluate_mean_value,
        "mean value coordinates: vertex weights, linear in the cage (Ju et al. 2005)"),
)

#: The kinds' names, in table order.
KIND_NAMES: tuple[str, ...] = tuple(k.name for k in KINDS)

_BY_NAME = {k.name: k for k in KINDS}
_BY_CLASS = {k.binding: k for k in KINDS}


def kind(name, parameter: str = "coordinates") -> CoordinateKind:
    """The entry of a kind by name; :class:`ParameterError` naming ``parameter`` otherwise."""
    if not isinstance(name, str) or name not in _BY_NAME:
        raise ParameterError(parameter, f"must be one of {', '.join(KIND_NAMES)}; got {name!r}")
    return _BY_NAME[name]


def kind_of(binding) -> CoordinateKind:
    """The entry of a binding object's kind.

    Raises
    ------
    ParameterError
        If ``binding`` is not one of the binding classes (the message names ``binding``).
    """
    entry = _BY_CLASS.get(type(binding))
    if entry is None and getattr(type(binding), "is_compressed", False):
        return kind(binding.kind)       # a CompressedBinding (of the layer above this one)
    if entry is None:
        names = ", ".join(k.binding.__name__ for k in KINDS[:-1])
        raise ParameterError("binding", f"must be a {names} or {KINDS[-1].binding.__name__}; "
                                        f"got {type(binding).__name__}")
    return entry
