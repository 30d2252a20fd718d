"""The paper's experimental analysis in closed loop (section "Experimental analysis").

- the four RMSE indicators (Eqs. RMSE_eq1..4) are :mod:`rtmd.core.indicators`, shared with the daemon.
- :mod:`rtmd.experiment.scenarios`: S1 and S2 of shared/spec/scenarios.md and the paper's figures.
- :mod:`rtmd.experiment.overrides`: ``--plant key=value`` overrides of the plant (robustness).
- :mod:`rtmd.experiment.harness`: one closed-loop run through the daemon's control loop.
- :mod:`rtmd.experiment.robustness`: the robustness set (a real mold differs from its model).
- :mod:`rtmd.experiment.report`: tables, CSV, JSON and the results page; figures in
  :mod:`rtmd.experiment.figures`.
"""
from __future__ import annotations

__all__: list[str] = []
