"""The evaluation parameters: one table entry each, read by every layer that names them.

An evaluation parameter is a value that shapes the deformation at evaluation time (it may be
animated; changing it needs no rebind). Each entry of :data:`PARAMETERS` defines one, once:
its Python name (the keyword of :func:`usd_somigliana.deform` or of the USD evaluator), its
USD attribute and tokens, its command-line option, its range or choices, its fallback and a
one-line description. The numpy API checks values with :meth:`Parameter.check`, the USD
reader and writer convert with :meth:`Parameter.to_usd` / :meth:`Parameter.from_usd`, the
validators ask :meth:`Parameter.usd_problem`, the schema tests compare the fallbacks with
``schemas/schema.usda``, and the command line builds its options from the entries that have
one. This module imports nothing of USD.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .util.checks import ParameterError, check_bool, check_choice, check_real, interval_text

__all__ = [
    "BIND_OPTIONS",
    "DEFAULT_TOLERANCE",
    "DEFORM_PARAMETERS",
    "MAX_TOLERANCE",
    "NAMESPACE",
    "OVERRIDABLE",
    "PARAMETERS",
    "Parameter",
    "check_tolerance",
    "parameter",
]

#: Namespace of every property of the binding schema.
NAMESPACE = "somigliana"


@dataclass(frozen=True)
class Parameter:
    """One evaluation parameter (see the module docstring).

    Attributes
    ----------
    name : str
        Python name: a keyword of :func:`usd_somigliana.deform` (``scope == "deform"``) or of
        the USD evaluator (``scope == "stage"``), and a field of
        :class:`usd_somigliana.usd.BindingParameters`.
    usd_name : str
        The attribute's name without its namespace (``somigliana:<usd_name>``).
    value : {"real", "choice", "bool", "name"}
        What the values are: a real number in :attr:`interval`, one of :attr:`choices`, a
        bool, or a free name (a USD token such as a primvar name).
    fallback
        The Python value used when nothing is authored (the schema's fallback).
    doc : str
        One line: what the parameter does.
    scope : {"deform", "stage"}
        ``"deform"``: a keyword of :func:`usd_somigliana.deform`, read by the coordinate kinds
        that list it (:mod:`usd_somigliana.kinds`); ``"stage"``: applied by the USD evaluator
        to every kind (envelope, masks, mode).
    interval : (lo, hi, lo_open, hi_open), optional
        The range of a real parameter.
    choices : tuple of (python value, USD token), optional
        The values of a choice parameter, in both vocabularies.
    uniform : bool
        Stored as a ``uniform`` attribute (not animatable).
    flag : str, optional
        The command-line option that sets it at ``bind`` (and overrides it at ``deform``
        when :attr:`deform_option`).
    deform_option : bool
        ``deform`` (and the USD evaluator's keywords) can override it for one bake; False
        for what only ``bind`` authors (envelope, weight primvar, mode).
    symbol : str, optional
        The short name the command line's messages use (``nu``, ``gamma``).
    metavar : str, optional
        The option's placeholder in ``--help``.
    singular : str, optional
        Said after the interval when a value reaches the open upper bound (why it is open).
    """

    name: str
    usd_name: str
    value: str
    fallback: object
    doc: str
    scope: str = "deform"
    interval: tuple | None = None
    choices: tuple = ()
    uniform: bool = False
    flag: str | None = None
    deform_option: bool = True
    symbol: str | None = None
    metavar: str | None = None
    singular: str = ""

    # --- names -----------------------------------------------------------------------

    @property
    def attribute(self) -> str:
        """The USD attribute, ``somigliana:<usd_name>``."""
        return f"{NAMESPACE}:{self.usd_name}"

    @property
    def value_type(self) -> str:
        """The Sdf value type name of the attribute (``float``, ``token`` or ``bool``)."""
        return {"real": "float", "choice": "token", "bool": "bool", "name": "token"}[self.value]

    @property
    def python_choices(self) -> tuple[str, ...]:
        return tuple(p for p, _ in self.choices)

    @property
    def tokens(self) -> tuple[str, ...]:
        """The USD tokens of a choice parameter (empty otherwise)."""
        return tuple(t for _, t in self.choices)

    @property
    def range_text(self) -> str:
        """The range as the documentation and the messages write it."""
        if self.value == "real":
            return interval_text(*self.interval)
        if self.value == "choice":
            return ", ".join(self.python_choices)
        return "bool" if self.value == "bool" else "a name"

    # --- Python values ---------------------------------------------------------------

    def check(self, value, name: str | None = None):
        """The validated Python value; :class:`ParameterError` naming ``name`` (default the
        parameter's Python name) otherwise."""
        name = name or self.name
        if self.value == "real":
            try:
                return check_real(value, name, *self.interval)
            except ParameterError:
                if not (self.singular and _at_or_above(value, self.interval[1])):
                    raise
                raise ParameterError(name, f"must be in {interval_text(*self.interval)} "
                                           f"{self.singular}; got {value!r}") from None
        if self.value == "choice":
            return check_choice(value, name, self.python_choices)
        if self.value == "bool":
            return check_bool(value, name)
        if not isinstance(value, str):
            raise ParameterError(name, f"must be a str; got {value!r}")
        return value

    # --- USD values ------------------------------------------------------------------

    @property
    def usd_fallback(self):
        """The fallback as USD stores it (a token for choices)."""
        return self.to_usd(self.fallback)

    def to_usd(self, value):
        """A Python value as the attribute stores it (choices become their tokens)."""
        if self.value == "choice":
            return dict(self.choices)[value]
        if self.value == "real":
            return float(value)
        if self.value == "bool":
            return bool(value)
        return str(value)

    def usd_problem(self, value) -> str | None:
        """Why a value read from USD is invalid (``"is 0.7; must be in (-1, 0.5)"``), or None."""
        if self.value == "choice":
            if value not in self.tokens:
                return f"is {value!r}; allowed: {', '.join(self.tokens)}"
            return None
        if self.value == "bool":
            return None if isinstance(value, (bool, np.bool_)) else f"is {value!r}, not a bool"
        if self.value == "name":
            return None if isinstance(value, str) else f"is {value!r}, not a token"
        try:
            v = float(value)
        except (TypeError, ValueError):
            return f"is {value!r}, not a number"
        lo, hi, lo_open, hi_open = self.interval
        ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and \
            (v < hi if hi_open else v <= hi)
        if not ok:
            return f"is {v:g}; must be {_range_words(self.interval)}"
        return None

    def from_usd(self, value):
        """The Python value of a valid USD value (tokens become the Python choice).

        Call :meth:`usd_problem` first; an invalid value raises ``KeyError`` or ``ValueError``.
        """
        if self.value == "choice":
            return {t: p for p, t in self.choices}[value]
        if self.value == "real":
            return float(value)
        if self.value == "bool":
            return bool(value)
        return str(value)


def _at_or_above(value, hi: float) -> bool:
    """A number (not a bool) at or above ``hi``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        return False
    return float(value) >= hi


def _range_words(interval: tuple) -> str:
    lo, hi, lo_open, _ = interval
    if math.isinf(hi):
        return f"finite and {'>' if lo_open else '>='} {lo:g}"
    return f"in {interval_text(*interval)}"


#: The largest bulge factor: the normal stretch lambda exp(gamma beta) has |beta| <= 1/2 with
#: the solid-angle measure, so gamma = 100 already scales a bent face's traction by up to
#: e^50; far beyond any useful look, and short of float32's range (e^88) that the product
#: would overflow. Larger values are refused rather than turned into infinities.
BULGE_MAX = 100.0

#: Every evaluation parameter, in the order the schema lists them.
PARAMETERS: tuple[Parameter, ...] = (
    Parameter("poisson_ratio", "poissonRatio", "real", 0.0,
              "Poisson ratio nu: how the material resists volume change",
              interval=(-1.0, 0.5, True, True), flag="--poissonRatio", symbol="nu",
              metavar="NU", singular="(0.5, incompressible, is singular)"),
    Parameter("bulge", "bulge", "real", 0.0,
              "bulge factor gamma (0: no bulge)",
              interval=(0.0, BULGE_MAX, False, False), flag="--bulge", symbol="gamma",
              metavar="G"),
    Parameter("blend", "blend", "real", 1.0,
              "0 global (similarity), 1 local (corotational)",
              interval=(0.0, 1.0, False, False), flag="--blend", symbol="blend", metavar="B"),
    Parameter("bulge_type", "bulgeType", "choice", "solid_angle",
              "how the bulge measures a face's bending: solid angle or swept volume",
              choices=(("solid_angle", "solidAngle"), ("swept_volume", "sweptVolume"))),
    Parameter("force_balance", "forceBalance", "bool", True,
              "project the tractions onto zero net force"),
    Parameter("face_rotation", "faceRotation", "choice", "polar",
              "face rotations: polar decomposition, or the first-edge frame of the "
              "authors' code", choices=(("polar", "polar"), ("first_edge", "firstEdge")),
              uniform=True),
    Parameter("rotation_blend", "rotationBlend", "choice", "log",
              "blend rotations as rotation vectors (log) or with the Cayley map",
              choices=(("log", "log"), ("cayley", "cayley")), uniform=True),
    Parameter("envelope", "envelope", "real", 1.0,
              "0 gives the input points, 1 the fully deformed points",
              scope="stage", interval=(0.0, 1.0, False, False), flag="--envelope",
              deform_option=False, symbol="envelope", metavar="E"),
    Parameter("weight_primvar", "weightPrimvar", "name", "",
              "a float vertex primvar in [0, 1] masking the deformation per point (empty: none)",
              scope="stage", uniform=True, flag="--weightPrimvar", deform_option=False,
              symbol="weightPrimvar", metavar="PRIMVAR"),
    Parameter("mode", "mode", "choice", "replace",
              "replace the points by the deformed ones, or add the cage's displacement "
              "(keeps the mesh's own animation)",
              scope="stage", choices=(("replace", "replace"), ("additive", "additive")),
              uniform=True, flag="--mode", deform_option=False, symbol="mode",
              metavar="MODE"),
    Parameter("stretch_primvars", "stretchPrimvars", "bool", False,
              "bake primvars:somigliana:stretch and primvars:somigliana:principalStretch "
              "(area and principal stretch per point) with the points",
              scope="stage", uniform=True),
)

_BY_NAME = {p.name: p for p in PARAMETERS}

#: The parameters that ``bind`` sets from the command line (and ``usd.bind`` takes as
#: keywords): those with an option.
BIND_OPTIONS: tuple[Parameter, ...] = tuple(p for p in PARAMETERS if p.flag)

#: The parameters that ``bind`` sets and ``deform`` overrides from the command line (and the
#: USD evaluator takes as keywords).
OVERRIDABLE: tuple[Parameter, ...] = tuple(p for p in BIND_OPTIONS if p.deform_option)

#: The keywords of :func:`usd_somigliana.deform`, in table order.
DEFORM_PARAMETERS: tuple[Parameter, ...] = tuple(p for p in PARAMETERS if p.scope == "deform")


def parameter(name: str) -> Parameter:
    """The entry of a parameter by its Python name."""
    return _BY_NAME[name]


# --- the compression tolerance of a bind ---------------------------------------------------

#: Tolerances at or above this are refused (a tenth of the cage is no longer a deformer).
MAX_TOLERANCE = 0.1

#: The tolerance ``usdsomigliana bind`` compresses with unless told (``--tolerance``).
DEFAULT_TOLERANCE = 1e-5


def check_tolerance(tolerance, name: str = "tolerance") -> float | None:
    """None (dense, exact), or a real number in (0, :data:`MAX_TOLERANCE`); 0 means None."""
    if tolerance is None:
        return None
    if isinstance(tolerance, (bool, np.bool_)) or not isinstance(
            tolerance, (int, float, np.integer, np.floating)):
        raise ParameterError(name, f"must be None or a number in [0, {MAX_TOLERANCE:g}); got "
                                   f"{tolerance!r}")
    value = float(tolerance)
    if not (math.isfinite(value) and 0.0 <= value < MAX_TOLERANCE):
        raise ParameterError(name, f"must be None or a number in [0, {MAX_TOLERANCE:g}) (a "
                                   f"fraction of the cage's extent); got {tolerance!r}")
    return value or None
