"""usd_somigliana: Somigliana, Green and mean value cage coordinates and deformation.

The numerical core (this package without its ``usd`` subpackage) takes and returns numpy
arrays and never imports pxr. Importing the package compiles nothing: the numba kernels
compile (or load from their on-disk cache) on first use.
"""

from .autocage import make_cage
from .binding.objects import GreenBinding, MeanValueBinding, SomiglianaBinding
from .compression import CompressedBinding
from .coordinates import green_coordinates, mean_value_coordinates, somigliana_coordinates
from .coordinates2d import (
    green_coordinates_2d,
    mean_value_coordinates_2d,
    somigliana_coordinates_2d,
)
from .deform import deform
from .geometry.cage import validate_cage, validate_polygon
from .util.checks import ParameterError
from .util.plugin_path import schema_plugin_path

__version__ = "0.1.0"

__all__ = [
    "CompressedBinding",
    "GreenBinding",
    "MeanValueBinding",
    "ParameterError",
    "SomiglianaBinding",
    "__version__",
    "deform",
    "green_coordinates",
    "green_coordinates_2d",
    "make_cage",
    "mean_value_coordinates",
    "mean_value_coordinates_2d",
    "schema_plugin_path",
    "somigliana_coordinates",
    "somigliana_coordinates_2d",
    "validate_cage",
    "validate_polygon",
]
