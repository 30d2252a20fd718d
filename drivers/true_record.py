"""Recording of the simulated station's true temperatures (the judge's view of a HIL run).

Every ``period_s`` plant seconds (10 by default, the sampling of the
indicators in scenarios.md) one CSV row ``time_s,T1..T14`` of the noiseless
plant temperatures at the 14 thermocouple positions, whether fitted or not.
Rows are appended as one complete line per write and flushed, so a reader (or
a crash) never sees half a row; an existing file is continued only if its
header matches.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import IO

from rtmd.drivers.sim import StationModel
from rtmd.drivers.station import N_TEMPERATURES

__all__ = ["TRUE_RECORD_PERIOD_S", "TRUE_RECORD_HEADER", "TrueTemperatureRecorder"]

#: Plant seconds between recorded rows.
TRUE_RECORD_PERIOD_S = 10.0
TRUE_RECORD_HEADER = "time_s," + ",".join(f"T{k + 1}" for k in range(N_TEMPERATURES))
#: Decimals written per temperature, C.
RECORD_DECIMALS = 4


class TrueTemperatureRecorder:
    """Appends the model's true temperatures to a CSV every ``period_s`` plant seconds.

    Parameters
    ----------
    path : CSV file (created with its header, or continued if the header matches).
    model : the station model to watch (registers itself as a tick listener).
    period_s : plant seconds between rows (a multiple of the 100 ms tick).
    fsync : also fsync each row (durable across power loss, slower).
    """

    def __init__(self, path: str | Path, model: StationModel, *, period_s: float = TRUE_RECORD_PERIOD_S,
                 fsync: bool = False) -> None:
        self.path = Path(path)
        self.model = model
        self.ticks_per_row = model.timing.ticks(period_s, "record period")
        self.fsync = fsync
        self.rows = 0
        self._fh: IO[str] | None = self._open()
        if model.tick % self.ticks_per_row == 0:
            self._write(model)
        model.tick_listeners.append(self._on_tick)

    def _open(self) -> IO[str]:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists() and self.path.stat().st_size > 0:
            with self.path.open() as fh:
                first = fh.readline().rstrip("\n")
            if first != TRUE_RECORD_HEADER:
                raise ValueError(f"{self.path}: existing file has header {first[:60]!r}, "
                                 f"expected {TRUE_RECORD_HEADER[:60]!r}...; refusing to append")
            return self.path.open("a", encoding="utf-8")
        fh = self.path.open("a", encoding="utf-8")
        fh.write(TRUE_RECORD_HEADER + "\n")
        fh.flush()
        return fh

    def _write(self, model: StationModel) -> None:
        if self._fh is None:
            return
        t = model.true_temperatures()
        line = f"{model.time_s:.1f}," + ",".join(f"{v:.{RECORD_DECIMALS}f}" for v in t) + "\n"
        self._fh.write(line)
        self._fh.flush()
        if self.fsync:
            os.fsync(self._fh.fileno())
        self.rows += 1

    def _on_tick(self, model: StationModel) -> None:
        if model.tick % self.ticks_per_row == 0:
            self._write(model)

    def close(self) -> None:
        """Stop recording and close the file."""
        if self._on_tick in self.model.tick_listeners:
            self.model.tick_listeners.remove(self._on_tick)
        if self._fh is not None:
            self._fh.close()
            self._fh = None
