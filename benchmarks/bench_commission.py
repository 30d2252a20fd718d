"""Commissioning on a perturbed family of simulated molds: recovered parameters, validation, time.

Run (one BLAS thread)::

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_commission.py [--budget-h 12]
        [--resolution test] [--write docs/commissioning.md]

For each plant of :data:`PLANTS` (the nominal mold first, then perturbed ones), ``commission()``
runs steps (a)-(f) in process against a SimStation over that plant, driven in lock step
(:class:`~rtmd.commissioning.runner.ExplicitClock`), with the bench timing of
``tests/commissioning/conftest.py`` (input refresh 1 s, the plant integrated every 20 s, supervision
every 10 s; the current check and the interlocks run as on a mold). It prints, and with ``--write``
writes as Markdown: per plant the recovered ambient and offsets against the truth, the heater gain
of the weakened heater (and every gain's ratio to the nominal plant's commissioning, whose
structural bias the two share), the loss coefficients, the held-out validation RMS of the shipped
and the commissioned ROM, the hottest reading and true temperature against max-c, the heaters-off
read-back, plant hours used and wall time.
"""
from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from rtmd.commissioning.runner import CommissionSettings, ExplicitClock, commission
from rtmd.daemon.config import safety_settings_for
from rtmd.drivers.sim import SimStation, StationModel, StationTiming
from rtmd.model.rom import reference_rom
from rtmd.mold import reference_mold
from rtmd.plant.thermal import PlantSettings, ThermalPlant
from rtmd.safety.settings import SafetySettings

#: Bench timing (tests/commissioning/conftest.py).
REFRESH_S = 1.0
CYCLES_PER_STEP = 10
SUPERVISION_S = 10.0
WATCHDOG_S = 60.0
MAX_C = 185.0


@dataclass(frozen=True)
class Plant:
    """A perturbed plant: label, conductivity, ambient, offsets of T1.., per-heater power factors."""

    label: str
    k: float | None = None
    ambient_c: float = 23.0
    offsets: tuple[float, ...] = ()
    power: dict = field(default_factory=dict)
    seed: int = 11

    def settings(self, resolution: str, n_sensors: int, heater_ids: list[str]) -> PlantSettings:
        scale = tuple(float(self.power.get(h, 1.0)) for h in heater_ids)
        offs = tuple(self.offsets) + (0.0,) * (n_sensors - len(self.offsets))
        return PlantSettings(resolution=resolution, steel_conductivity_w_mk=self.k, ambient_c=self.ambient_c,
                             sensor_offsets_c=offs, heater_power_scale=scale, seed=self.seed)


PLANTS = (
    Plant("nominal"),
    Plant("k=33, ambient 18, T1 +0.3 T3 -0.4 T5 +0.35, U3 -10 %", k=33.0, ambient_c=18.0,
          offsets=(0.3, 0.0, -0.4, 0.0, 0.35), power={"U3": 0.9}, seed=12),
    Plant("k=35.5, ambient 30, T2 -0.5 T4 +0.4 T6 -0.3, U17 -10 %", k=35.5, ambient_c=30.0,
          offsets=(0.0, -0.5, 0.0, 0.4, 0.0, -0.3), power={"U17": 0.9}, seed=13),
)


class Watch:
    """Hottest true thermocouple temperature over the run (tick listener)."""

    def __init__(self) -> None:
        self.hottest = -np.inf

    def __call__(self, m: StationModel) -> None:
        self.hottest = max(self.hottest, float(np.max(m.true_temperatures())))


def run_one(p: Plant, *, budget_h: float, resolution: str, out: Path) -> dict:
    mold = reference_mold()
    prior = reference_rom()
    plant = ThermalPlant(mold, p.settings(resolution, len(mold.sensor_ids), list(mold.heater_ids)))
    model = StationModel(plant, timing=StationTiming(refresh_s=REFRESH_S), plant_cycles_per_step=CYCLES_PER_STEP)
    watch = Watch()
    model.tick_listeners.append(watch)
    station = SimStation(model, watchdog_timeout_s=WATCHDOG_S)
    safety = safety_settings_for(SafetySettings(), SUPERVISION_S)
    s = CommissionSettings(budget_s=budget_h * 3600.0, max_c=MAX_C, supervision_s=SUPERVISION_S,
                           current_window_s=safety.current_window_s, seed=1)
    t0 = time.perf_counter()
    outcome, result = asyncio.run(commission(station=station, mold=mold, prior=prior, safety=safety, settings=s,
                                             out_dir=out, clock=ExplicitClock(model)))
    wall = time.perf_counter() - t0
    if result is None:
        return {"plant": p, "status": outcome.status, "reason": outcome.reason}
    f = result.fit
    true_off = np.zeros(len(mold.sensor_ids))
    true_off[:len(p.offsets)] = p.offsets
    true_pow = np.array([p.power.get(h, 1.0) for h in mold.heater_ids])
    v = result.validation
    return {"plant": p, "status": outcome.status, "ambient": f.ambient_c, "ambient_se": f.ambient_se_c,
            "offset_err": float(np.max(np.abs(f.offsets_c - true_off))), "offsets": f.offsets_c,
            "gains": f.params.gains, "gains_se": f.gains_se, "true_power": true_pow, "loss": f.params.loss,
            "loss_labels": f.params.loss_labels, "free": v.free_run_overall_k, "one": v.one_step_overall_k,
            "models": v.models, "hottest": outcome.hottest_c, "hottest_true": watch.hottest,
            "off": outcome.heaters_off, "plant_h": outcome.plant_s / 3600.0, "wall": wall,
            "electrical": outcome.electrical_ratio, "cuts": outcome.guard_cuts}


def markdown(rows: list[dict], *, budget_h: float, resolution: str, command: str) -> str:
    mold = reference_mold()
    ids_u = list(mold.heater_ids)
    nominal = rows[0]
    lines = ["# Commissioning: measured on a perturbed family", "",
             f"Produced by `{command}` (in process: the SimStation over the 3D plant at `{resolution}` "
             f"resolution, driven in lock step; station input refresh {REFRESH_S:g} s, plant integrated every "
             f"{CYCLES_PER_STEP * 2:g} s, supervision every {SUPERVISION_S:g} s; budget {budget_h:g} plant h, "
             f"max-c {MAX_C:g} C). The FE-derived prior is the shipped ROM (identified on the nominal-convection "
             "plant at `test` resolution); every plant here has the variable convection laws.", "",
             "## Recovered parameters", "",
             "| plant | ambient C (true) | max offset error C | weakened heater: thermal gain, electrical ratio "
             "(true power) | gain / nominal's - true power, worst heater | losses x (upper, lower) |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        if "gains" not in r:
            lines.append(f"| {r['plant'].label} | {r['status']}: {r.get('reason', '')} | | | | |")
            continue
        p = r["plant"]
        weak = [j for j, h in enumerate(ids_u) if h in p.power]
        wtxt = ", ".join(f"{ids_u[j]} {r['gains'][j]:.3f} +- {r['gains_se'][j]:.3f}, {r['electrical'][j]:.3f} "
                         f"({r['true_power'][j]:.2f})" for j in weak) or "-"
        ratio = r["gains"] / nominal["gains"] - r["true_power"]
        jw = int(np.argmax(np.abs(ratio)))
        rtxt = "-" if r is nominal else f"{ids_u[jw]} {ratio[jw]:+.3f}"
        lines.append(f"| {p.label} | {r['ambient']:.2f} +- {r['ambient_se']:.2f} ({p.ambient_c:g}) | "
                     f"{r['offset_err']:.3f} | {wtxt} | {rtxt} | "
                     + ", ".join(f"{1 + lam:.3f}" for lam in r["loss"]) + " |")
    lines += ["", "Heater gains per plant (the ROM's effective gain factor; belts above 1 on every plant, the "
              "nominal one included, because the FE prior's constant h = 15 W/(m2 K) over-states the lateral "
              "faces' losses):", "",
              "| heater | " + " | ".join(r["plant"].label.split(",")[0] for r in rows if "gains" in r) + " |",
              "|---|" + "---|" * sum("gains" in r for r in rows)]
    for j, h in enumerate(ids_u):
        lines.append(f"| {h} | " + " | ".join(f"{r['gains'][j]:.3f}" for r in rows if "gains" in r) + " |")
    lines += ["", "## Validation (held-out last 25 % of the run, RMS against the readings, all 14 channels)", "",
              "| plant | shipped free-run K | commissioned free-run K | shipped one-step K | "
              "commissioned one-step K |", "|---|---|---|---|---|"]
    for r in rows:
        if "free" in r:
            lines.append(f"| {r['plant'].label} | {r['free'][0]:.3f} | {r['free'][-1]:.3f} | {r['one'][0]:.3f} | "
                         f"{r['one'][-1]:.3f} |")
    lines += ["", "## Safety and cost", "",
              "| plant | hottest reading C | hottest true C | guard cuts | heaters off read back | plant h used | "
              "wall s |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        if "free" in r:
            off = r["off"]
            lines.append(f"| {r['plant'].label} | {r['hottest']:.1f} | {r['hottest_true']:.1f} | {r['cuts']} | "
                         f"{off.get('confirmed')} (enable {off.get('enabled')}, {off.get('max_current_a')} A) | "
                         f"{r['plant_h']:.2f} | {r['wall']:.0f} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--budget-h", type=float, default=12.0)
    ap.add_argument("--resolution", default="test")
    ap.add_argument("--plants", type=int, default=len(PLANTS), help="run the first N plants")
    ap.add_argument("--write", type=Path, default=None, help="write the Markdown section to this file")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, p in enumerate(PLANTS[:args.plants]):
            r = run_one(p, budget_h=args.budget_h, resolution=args.resolution, out=Path(tmp) / f"p{i}")
            rows.append(r)
            print(f"{p.label}: {r['status']} "
                  + (f"ambient {r['ambient']:.2f}, offset error {r['offset_err']:.3f}, free-run "
                     f"{r['free'][0]:.3f} -> {r['free'][-1]:.3f} K, wall {r['wall']:.0f} s" if "free" in r else
                     r.get("reason", "")), flush=True)
    cmd = "benchmarks/bench_commission.py" + (f" --budget-h {args.budget_h:g}" if args.budget_h != 12.0 else "") \
        + (f" --resolution {args.resolution}" if args.resolution != "test" else "")
    text = markdown(rows, budget_h=args.budget_h, resolution=args.resolution, command=cmd)
    print(text)
    if args.write is not None:
        head = args.write.read_text().split("<!-- measured -->")[0] if args.write.exists() else ""
        args.write.write_text(head + "<!-- measured -->\n" + text if head else text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
