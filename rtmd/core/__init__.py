"""Shared core types and maths: the bottom layer every other package may import.

Nothing here imports another rtmd package except :mod:`rtmd.mold` (the mold definition).
:mod:`rtmd.core.snapshot` is the station's input snapshot in engineering units (the fieldbus
contract's data, without any bus), :mod:`rtmd.core.convection` the natural-convection law of the
mold's faces, :mod:`rtmd.core.indicators` the paper's tracking indicators.
"""
