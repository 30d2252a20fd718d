"""Fixtures of the deployment tests: the external tools, and a real ``rtmd run`` on the bench config.

A tool (promtool, prometheus, systemd-analyze) that is missing skips its tests with the reason,
except under ``CI`` (set to anything but ""/"0"/"false"): there ``deploy/ci-tools.sh`` installs it
once per session and a tool still missing fails the test.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

__all__ = ["ROOT", "require_tool", "RunningDaemon", "start_daemon", "scrape_names", "BENCH_SIM", "BENCH_TIME_SCALE"]

#: The repository.
ROOT = Path(__file__).resolve().parents[2]
#: The bench config the HIL recipe and these tests run (docs/hil-bench.md).
BENCH_SIM = ROOT / "deploy" / "bench" / "sim.toml"
#: Plant seconds per wall second of the test daemon: Ts = 200 s is 10 s of wall time. The in-process
#: plant shares the daemon's core; S = 20 stays well below its speed (docs/benchmarks.md).
BENCH_TIME_SCALE = 20.0
#: Wall seconds a daemon may take from exec to its exporter listening (imports, ROM, controller).
STARTUP_TIMEOUT_S = 60.0
#: Wall seconds a daemon may take to exit after SIGTERM (heaters off, records, checkpoint).
STOP_TIMEOUT_S = 20.0
#: The JSON log event carrying the bound exporter port.
_PORT_EVENT = "scheduler_started"

_ci_install_tried = False


def in_ci() -> bool:
    """Whether the tests run under CI (the ``CI`` environment variable is set and not false)."""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def require_tool(name: str) -> str:
    """The path of ``name``; skip when it is missing outside CI, install it (or fail) under CI."""
    global _ci_install_tried
    path = shutil.which(name)
    if path:
        return path
    if not in_ci():
        pytest.skip(f"{name} is not installed (bash deploy/ci-tools.sh installs it; CI always runs this)")
    if not _ci_install_tried:
        _ci_install_tried = True
        subprocess.run(["bash", str(ROOT / "deploy" / "ci-tools.sh")], check=False, timeout=900)
    path = shutil.which(name)
    if not path:
        pytest.fail(f"{name} is missing under CI and deploy/ci-tools.sh could not install it")
    return path


def scrape_names(text: str) -> set[str]:
    """Metric names in a text exposition: every sample's name and every ``# TYPE`` family."""
    names: set[str] = set()
    for line in text.splitlines():
        if line.startswith("# TYPE "):
            names.add(line.split()[2])
        elif line and not line.startswith("#"):
            names.add(re.split(r"[{\s]", line, maxsplit=1)[0])
    return names


@dataclass
class RunningDaemon:
    """A ``rtmd run`` subprocess with its exporter's URL and its state directory."""

    proc: subprocess.Popen[str]
    port: int
    state: Path
    log_path: Path
    env: dict[str, str] = field(default_factory=dict)

    @property
    def metrics_url(self) -> str:
        """The exporter's URL."""
        return f"http://127.0.0.1:{self.port}/metrics"

    def scrape(self) -> str:
        """One scrape of the exporter (text format)."""
        with urllib.request.urlopen(self.metrics_url, timeout=5) as r:
            return r.read().decode()

    def sample(self, name: str) -> float | None:
        """The value of an unlabelled sample in a fresh scrape (None when absent)."""
        for line in self.scrape().splitlines():
            if line.startswith(name + " "):
                return float(line.split()[1])
        return None

    def wait_cycles(self, n: int, timeout_s: float) -> float:
        """Wait until ``rtmd_cycles_total`` reaches ``n``; return it."""
        deadline = time.monotonic() + timeout_s
        while True:
            v = self.sample("rtmd_cycles_total") or 0.0
            if v >= n:
                return v
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"daemon reached {v} cycles, not {n}; log:\n{self.log_tail()}")
            time.sleep(0.2)

    def log_tail(self, n: int = 30) -> str:
        """The last lines of the daemon's output."""
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])

    def stop(self) -> int:
        """SIGTERM and wait; return the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(STOP_TIMEOUT_S)
        return int(self.proc.returncode)


def start_daemon(state: Path, *, config: Path = BENCH_SIM, time_scale: float = BENCH_TIME_SCALE,
                 extra_env: dict[str, str] | None = None) -> RunningDaemon:
    """Start ``rtmd run --config CONFIG --time-scale S`` with outputs in ``state`` and any free metrics port."""
    state.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.update({"RTMD_SERVICE__STATE_DIRECTORY": str(state), "RTMD_METRICS__PORT": "0",
                "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
    env.update(extra_env or {})
    log_path = state / "daemon.log"
    log = log_path.open("w")
    proc = subprocess.Popen([sys.executable, "-m", "rtmd.cli", "run", "--config", str(config),
                             "--time-scale", f"{time_scale:g}", "--allow-root"],  # CI runs as root
                            cwd=state, env=env, stdout=log, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while time.monotonic() < deadline:
        for line in log_path.read_text(errors="replace").splitlines():
            if _PORT_EVENT in line:
                try:
                    port = json.loads(line).get("metrics_port")
                except json.JSONDecodeError:
                    continue
                if port:
                    return RunningDaemon(proc, int(port), state, log_path, env)
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    proc.kill()
    proc.wait()
    raise AssertionError(f"rtmd run did not start its exporter; output:\n{log_path.read_text(errors='replace')}")


@pytest.fixture(scope="session")
def bench_daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningDaemon]:
    """One daemon on deploy/bench/sim.toml at S = 20, shared by the scrape and dashboard tests."""
    d = start_daemon(tmp_path_factory.mktemp("bench-daemon"))
    try:
        yield d
    finally:
        d.stop()


@pytest.fixture(scope="session")
def bench_scrape(bench_daemon: RunningDaemon) -> str:
    """A scrape of the bench daemon after two control cycles (a run of S1 in auto mode)."""
    bench_daemon.wait_cycles(2, timeout_s=60.0)
    return bench_daemon.scrape()
