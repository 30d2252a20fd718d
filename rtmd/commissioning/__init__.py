"""Commissioning a mold from its own data (issue 16, item 4): ``rtmd commission`` and ``rtmd identify --from-records``.

One module per step: :mod:`~rtmd.commissioning.checks` (a, heater and thermocouple check),
:mod:`~rtmd.commissioning.excitation` (b, profile and temperature guard),
:mod:`~rtmd.commissioning.greybox` (c, grey-box refinement of the FE ROM),
:mod:`~rtmd.commissioning.validation` (d), :mod:`~rtmd.commissioning.tuning` (e, zone PID tunings),
:mod:`~rtmd.commissioning.pipeline` and :mod:`~rtmd.commissioning.report` (f, artifacts and report);
:mod:`~rtmd.commissioning.runner` runs (a) and (b) on a station, :mod:`~rtmd.commissioning.records`
reads recorded runs, :mod:`~rtmd.commissioning.data` holds the data set. ``docs/commissioning.md``
describes the method and the figures measured on a perturbed family.
"""
