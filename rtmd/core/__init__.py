"""Shared core types and maths: the bottom layer every other package may import.

Nothing here imports another rtmd package (the mold definition, :mod:`rtmd.mold`, imports it).
:mod:`rtmd.core.snapshot` is the station's input snapshot in engineering units (the fieldbus
contract's data, without any bus), :mod:`rtmd.core.convection` the natural-convection law of the
mold's faces, :mod:`rtmd.core.indicators` the paper's tracking indicators, :mod:`rtmd.core.atomic`
the atomic file writes and :mod:`rtmd.core.validation` the one formatter of validation errors.
"""
