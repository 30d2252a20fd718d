"""The daemon's control cycle as a pipeline of small stages with typed, frozen hand-offs.

One control cycle (``docs/architecture.md``, "The control cycle")::

    read -> judge -> observe -> plan -> limit -> actuate -> record
    Reading  Judgement  Observation  Plan  (duties)  Actuation  CycleOutcome

- :mod:`.read`: ONE station read per cycle (:class:`Reading`).
- :mod:`.judge`: the safety layer's verdict on THIS snapshot before anything uses it
  (:class:`Judgement`: failed sensors, per-heater Umax, trip).
- :mod:`.observe`: the observer update on the usable readings (:class:`Observation`).
- :mod:`.plan`: the recipe's reference, then the controller, or the mode's own duties (:class:`Plan`).
- :mod:`.limit`: the one place for clipping, the rate limit and the power limit.
- :mod:`.actuate`: the one validation of the duties, at the driver boundary, and the write
  (:class:`Actuation`).
- :mod:`.record`: what one cycle leaves behind: the record row, the log line, the metrics
  (:class:`CycleOutcome`).

Each stage is a function or a small class over plain data (numpy arrays, the cores' own frozen
types), testable alone. :class:`rtmd.daemon.service.ControlLoop` runs them; the supervision tick
reuses read, judge and actuate.
"""
