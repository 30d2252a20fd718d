"""A real scrape of ``rtmd run`` on the bench config: ``promtool check metrics`` says nothing, the values are live."""
from __future__ import annotations

import math
import re
import subprocess

from tests.deploy.conftest import require_tool

#: Thermocouple channels of the reference mold (shared/spec/io-map.md).
N_CHANNELS = 14
#: Heaters of the reference mold.
N_HEATERS = 20


def samples(text: str, name: str) -> dict[str, float]:
    """label text -> value of every sample of ``name``."""
    out = {}
    for m in re.finditer(rf"^{name}(\{{[^}}]*\}})? (\S+)$", text, flags=re.M):
        out[m.group(1) or ""] = float(m.group(2))
    return out


def test_promtool_check_metrics_reports_nothing(bench_scrape: str) -> None:
    promtool = require_tool("promtool")
    r = subprocess.run([promtool, "check", "metrics"], input=bench_scrape, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "" and r.stderr.strip() == "", r.stdout + r.stderr


def test_scrape_is_a_live_run(bench_scrape: str) -> None:
    temps = samples(bench_scrape, "rtmd_temperature_celsius")
    assert len(temps) == N_CHANNELS and all(math.isfinite(v) and 0 < v < 100 for v in temps.values())
    duties = samples(bench_scrape, "rtmd_heater_duty_ratio")
    assert len(duties) == N_HEATERS and all(0.0 <= v <= 1.0 for v in duties.values())
    assert samples(bench_scrape, "rtmd_cycles_total")[""] >= 2
    assert samples(bench_scrape, 'rtmd_control_state')['{rtmd_control_state="auto"}'] == 1.0
    # the S1 recipe started from the mold's temperature and ramps: the reference is near the readings
    ref = samples(bench_scrape, "rtmd_reference_celsius")[""]
    control = [v for k, v in temps.items() if 'role="control"' in k]
    assert abs(ref - sum(control) / len(control)) < 10.0
