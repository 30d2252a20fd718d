"""The observer's perturbed family (issue 16, items 2 and 3): closed-loop S1/S2 runs, true indicators.

Usage::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/observer_family.py [--scenario S1 S2]
        [--controller symmetric] [--plant-set offsets|family|all] [--json out/observer_family.json]
        [--observer key=value ...]

Each plant of the set is run in closed loop through the daemon's control loop
(:func:`rtmd.experiment.harness.run_closed_loop`, test resolution, seed 0) with the
nominal shipped ROM. Printed per run: the four indicators from the true temperatures
over the scenario's fitted sensors (T1..T14 in S1, T1..T6 in S2), the final-hold max
|T - T_ref| (true), the RMS error of the observer's virtual-node estimates (T7..T14)
against the truth over the final hold, the observer's bias estimates at the end, the
model-health figures and the alarms raised.

``--observer key=value`` passes keyword arguments to the daemon's
:class:`~rtmd.estimation.observer.PerturbationObserver` (design comparison only: the
figures in docs/rom.md use the defaults, i.e. no ``--observer``).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import rtmd.daemon.service as service
from rtmd.core.indicators import INDICATOR_KEYS, window_mask
from rtmd.daemon.structured_log import configure_logging
from rtmd.experiment.harness import BenchSettings, run_closed_loop
from rtmd.experiment.overrides import parse_plant_overrides

#: Plants of the offsets set: three sensors of either sign, another three, all one sign, all six mixed.
OFFSET_PLANTS: tuple[tuple[str, ...], ...] = (
    (),
    ("offsets=0.4,0,-0.35,0,0.3,0",),
    ("offsets=0,0.35,0,0.4,0,-0.3",),
    ("offsets=0.4,0.4,0.4,0,0,0",),
    ("offsets=-0.5,0.5,-0.5,0.5,-0.5,0.5",),
)
#: Further plants of the family: conductivity, shop ambient, weaker heaters, and one combined.
OTHER_PLANTS: tuple[tuple[str, ...], ...] = (
    ("k=33",),
    ("ambient=15",),
    ("power=-10%",),
    ("k=33", "power=-10%", "offsets=0.4,0,-0.35,0,0.3,0"),
)
PLANT_SETS = {"offsets": OFFSET_PLANTS, "family": OFFSET_PLANTS + OTHER_PLANTS[:3],
              "all": OFFSET_PLANTS + OTHER_PLANTS}


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _patch_observer(kwargs: dict[str, Any]) -> None:
    """Make the daemon build its observer with ``kwargs`` on top of its own (design comparison)."""
    if not kwargs:
        return
    orig = service.build_components

    def build(cfg: Any) -> Any:
        comps = orig(cfg)
        base = comps.build_observer

        def make() -> Any:
            obs = base()
            return type(obs)(obs.model, **{**obs.construction_kwargs(), **kwargs})

        comps.build_observer = make
        return comps

    import rtmd.experiment.harness as harness
    harness.build_components = build  # type: ignore[assignment]


_SEEN: dict[str, Any] = {}


def _watch_health() -> None:
    """Keep the model-health figures of every cycle and the observer's last status (read-only)."""
    orig = service.ControlLoop._observe_health

    def watched(self: Any, t_s: float, est: Any) -> None:
        orig(self, t_s, est)
        h = self.health.last
        if self.runner is not None and h is not None:
            _SEEN.setdefault("health", []).append((t_s, h))
            _SEEN["status"] = self.observer_status()

    service.ControlLoop._observe_health = watched  # type: ignore[method-assign]


def _health_summary() -> dict[str, Any]:
    rows = _SEEN.get("health", [])
    full = [(t, h) for t, h in rows if h.window_full]
    t0 = rows[0][0] if rows else 0.0
    first = next((t - t0 for t, h in full if h.mismatch), None)
    def mx(key: str) -> float | None:
        vals = [getattr(h, key) for _, h in full if np.isfinite(getattr(h, key))]
        return max(vals) if vals else None
    return {"nis_mean": float(np.nanmean([h.nis / h.nis_dof for _, h in rows if h.nis_dof])) if rows else None,
            "max_nis_ratio": mx("nis_ratio"), "max_whiteness_ratio": mx("whiteness_ratio"),
            "first_mismatch_h": None if first is None else first / 3600.0}


def run_one(scenario: str, controller: str, plant: tuple[str, ...]) -> dict[str, Any]:
    """One closed-loop run and its figures (JSON-ready)."""
    ov = parse_plant_overrides(list(plant))
    _SEEN.clear()
    r = run_closed_loop(scenario, controller, overrides=ov, bench=BenchSettings())
    s = r.samples
    t_hold0, t_f = r.final_hold_s
    hold = window_mask(s.t_s, t_hold0, t_f)
    virt = list(range(6, 14))
    vn_rms = float("nan")
    if s.estimates_c is not None and hold.any():
        err = s.estimates_c[hold][:, virt] - s.true_c[hold][:, virt]
        vn_rms = float(np.sqrt(np.mean(err ** 2)))
    out = {
        "scenario": scenario, "controller": controller, "plant": ov.label(),
        "true": [getattr(r.from_truth, k) for k in INDICATOR_KEYS],
        "readings": [getattr(r.from_readings, k) for k in INDICATOR_KEYS],
        "final_hold_max_dev_true_c": r.final_hold_max_dev_true_c,
        "virtual_rms_final_hold_c": vn_rms,
        "alarms": sorted({str(a.get("code")) for a in r.alarms}),
        "alarm_times_s": {str(a.get("code")): float(a.get("t_s", 0.0)) for a in reversed(r.alarms)},
        "wall_s": r.wall_s,
    }
    st = _SEEN.get("status") or {}
    out["observer_bias_c"] = st.get("sensor_bias_c")
    out["ambient_c"] = st.get("ambient_c")
    out["ambient_source"] = st.get("ambient_source")
    out["health"] = _health_summary()
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the set and print one line per run."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", nargs="+", default=["S1", "S2"], choices=["S1", "S2"])
    p.add_argument("--controller", default="symmetric")
    p.add_argument("--plant-set", choices=sorted(PLANT_SETS), default="offsets")
    p.add_argument("--plant", nargs="+", default=None, help="one plant instead of a set (k=33 offsets=..., or nominal)")
    p.add_argument("--observer", nargs="+", default=[], metavar="KEY=VALUE")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    configure_logging("error", stream=sys.stderr)
    if hasattr(service.ControlLoop, "_observe_health"):
        _watch_health()
    _patch_observer({k: _parse_value(v) for k, _, v in (a.partition("=") for a in args.observer)})
    one = tuple(p for p in (args.plant or []) if p != "nominal")
    plants = (one,) if args.plant else PLANT_SETS[args.plant_set]
    print(f"observer {args.observer or 'defaults'}; cpus {os.cpu_count()}, load {os.getloadavg()[0]:.1f}", flush=True)
    rows = []
    for sc in args.scenario:
        for plant in plants:
            t0 = time.perf_counter()
            row = run_one(sc, args.controller, plant)
            rows.append(row)
            ind = " / ".join(f"{v:.2f}" for v in row["true"])
            bias = row.get("observer_bias_c")
            bias_s = "" if not bias else " bias " + ",".join(f"{v:+.2f}" for v in list(bias.values())[:6])
            h = row.get("health") or {}
            if h:
                bias_s += (f"  NIS/dof {h['nis_mean'] or float('nan'):.2f} max ratios {h['max_nis_ratio'] or 0:.2f}/"
                           f"{h['max_whiteness_ratio'] or 0:.2f} mismatch@{h['first_mismatch_h']}h")
            print(f"{sc} {row['plant']:<40} true {ind}  hold max {row['final_hold_max_dev_true_c']:.2f}  "
                  f"VN rms {row['virtual_rms_final_hold_c']:.2f}  alarms {row['alarms']}{bias_s}  "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
