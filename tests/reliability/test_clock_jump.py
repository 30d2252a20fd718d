"""The wall-clock jump of one process: time.time and datetime.now step, time.monotonic does not."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from rtmd.reliability.runner import CLOCK_JUMP_DIR, CLOCK_JUMP_VARIABLE

PROBE = """
import datetime, time, pathlib, sys
jump = pathlib.Path(sys.argv[1])
w0, m0, d0 = time.time(), time.monotonic(), datetime.datetime.now(datetime.timezone.utc).timestamp()
jump.write_text("-3600.0")
time.sleep(0.12)
w1, m1, d1 = time.time(), time.monotonic(), datetime.datetime.now(datetime.timezone.utc).timestamp()
print(w1 - w0, m1 - m0, d1 - d0)
"""


def _run(tmp_path: Path, with_variable: bool) -> list[float]:
    env = {**os.environ, "PYTHONPATH": str(CLOCK_JUMP_DIR)}
    if with_variable:
        env[CLOCK_JUMP_VARIABLE] = str(tmp_path / "jump")
    out = subprocess.run([sys.executable, "-c", PROBE, str(tmp_path / "jump")], env=env, capture_output=True,
                         text=True, timeout=30, check=True).stdout
    return [float(x) for x in out.split()]


def test_wall_clock_steps_back_and_monotonic_does_not(tmp_path: Path) -> None:
    dw, dm, dd = _run(tmp_path, True)
    assert 0.1 <= dm < 5.0
    assert abs(dw - (dm - 3600.0)) < 0.5 and abs(dd - (dm - 3600.0)) < 0.5


def test_without_the_variable_nothing_changes(tmp_path: Path) -> None:
    dw, dm, dd = _run(tmp_path, False)
    assert abs(dw - dm) < 0.5 and abs(dd - dm) < 0.5


def test_now_is_an_instance_of_the_replaced_class(tmp_path: Path) -> None:
    probe = ("import datetime; n = datetime.datetime.now(datetime.timezone.utc); "
             "print(isinstance(n, datetime.datetime), isinstance(n + datetime.timedelta(1), datetime.datetime), "
             "isinstance(datetime.datetime.utcnow(), datetime.datetime))")
    env = {**os.environ, "PYTHONPATH": str(CLOCK_JUMP_DIR), CLOCK_JUMP_VARIABLE: str(tmp_path / "jump")}
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=30,
                         check=True).stdout.split()
    assert out == ["True", "True", "True"]
