"""Deformation: what a moved cage says per frame, and the evaluation of a binding over frames.

:mod:`.cage_motion` analyses each deformed cage (similarity fit, face and vertex rotations,
stretches, bulge, tractions, Green face terms); :mod:`.evaluation` turns a binding and a
batch of frames into deformed points, one matrix product per batch.
"""
