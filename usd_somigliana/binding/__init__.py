"""Bindings: the objects that hold coordinates, their row kernels, and points outside.

:mod:`.objects` holds the binding classes of each kind, their stored layout and their product
with a batch's coefficients; :mod:`.rows` the kinds' row kernels (dense rows and the per-face
terms a sampled compression sums); :mod:`.extension` the points bound outside, on or in an
overlap of the cage (anchors, closest faces, face gradients).
"""
