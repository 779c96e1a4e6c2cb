"""2D coordinates for closed counter-clockwise polygon cages (placeholder, being written)."""


def somigliana_coordinates_2d(cage_points, points, *, chunk_size=None, progress=None):
    raise NotImplementedError


def green_coordinates_2d(cage_points, points, *, chunk_size=None, progress=None):
    raise NotImplementedError


def mean_value_coordinates_2d(cage_points, points, *, chunk_size=None, progress=None):
    raise NotImplementedError
