"""Excitation design and identification data sets (issue 3, step 1).

The ARX model of the paper (section "Reduced Order Model (ROM)") is identified
from simulated transients of the high-fidelity plant with the constant
convection coefficient of the nominal model. The design here is what a test
engineer would run on a real tool:

- a staircase of operating levels covering the working range (23..190 C),
  reached by 2 C/min ramps and held, the mean heating duty following it
  with a PI law on the mean control reading (common mode only);
- on top of that, on every heater independently, a multi-level pseudo-random
  duty perturbation (levels drawn from a fixed set, each held for a random
  whole number of sample periods), so all 20 inputs are excited in every
  direction and at every level, uncorrelated with each other and with the
  outputs' deviations.

Everything random comes from one ``numpy.random.Generator`` seeded by the
recorded seed, so a data set is reproducible from (design, seed, plant settings).

Units: temperatures C, rises K, duties 0..1, times s.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rtmd.plant.thermal import ThermalPlant

__all__ = [
    "ExcitationDesign",
    "IdentificationData",
    "IDENTIFICATION_DESIGN",
    "VALIDATION_DESIGN",
    "run_excitation",
    "perturbation_sequence",
]

#: Sample period of the ROM and of the controller, s (paper: Ts = 200 s).
DEFAULT_TS_S = 200.0
#: Ramp rate between levels, C/s (2 C/min, as the paper's recipes).
DEFAULT_RAMP_C_PER_S = 2.0 / 60.0
#: Perturbation levels as fractions of the perturbation amplitude.
DEFAULT_PERTURBATION_LEVELS = (-1.0, -0.5, 0.0, 0.5, 1.0)


@dataclass(frozen=True)
class ExcitationDesign:
    """A staircase of operating levels with multi-level pseudo-random duties on every heater.

    Parameters
    ----------
    levels_c : operating levels, C, visited in order (ramps between them).
    hold_s : time held at each level once reached, s.
    Ts_s : sample period, s (duties change only at samples).
    ramp_c_per_s : rate of the level reference between levels, C/s.
    perturbation_amplitude : amplitude of the per-heater perturbation, duty (0..1).
    perturbation_levels : perturbation levels as fractions of the amplitude.
    min_hold_samples, max_hold_samples : each perturbation level is held for a
        random whole number of samples in this range (inclusive).
    kp_per_k, ki_per_k_s : PI gains of the common-mode duty on the level error, 1/K and 1/(K s).
    max_base_duty : ceiling of the common-mode duty (room left for the perturbation).
    """

    levels_c: tuple[float, ...]
    hold_s: float
    Ts_s: float = DEFAULT_TS_S
    ramp_c_per_s: float = DEFAULT_RAMP_C_PER_S
    perturbation_amplitude: float = 0.3
    perturbation_levels: tuple[float, ...] = DEFAULT_PERTURBATION_LEVELS
    min_hold_samples: int = 1
    max_hold_samples: int = 6
    kp_per_k: float = 0.05
    ki_per_k_s: float = 2.0e-6
    max_base_duty: float = 0.85

    def __post_init__(self) -> None:
        if not self.levels_c:
            raise ValueError("ExcitationDesign.levels_c: at least one level is required")
        for name in ("hold_s", "Ts_s", "ramp_c_per_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"ExcitationDesign.{name} must be > 0, got {v}")
        if not 0.0 <= self.perturbation_amplitude <= 1.0:
            raise ValueError(f"ExcitationDesign.perturbation_amplitude must be within 0..1, "
                             f"got {self.perturbation_amplitude}")
        if not 1 <= self.min_hold_samples <= self.max_hold_samples:
            raise ValueError("ExcitationDesign: need 1 <= min_hold_samples <= max_hold_samples")
        if not 0.0 < self.max_base_duty <= 1.0:
            raise ValueError(f"ExcitationDesign.max_base_duty must be within (0, 1], got {self.max_base_duty}")

    def reference_c(self, ambient_c: float) -> NDArray[np.float64]:
        """The level reference at every sample, C (ramps from ``ambient_c``, then holds)."""
        ref: list[float] = []
        current = float(ambient_c)
        step = self.ramp_c_per_s * self.Ts_s
        n_hold = int(round(self.hold_s / self.Ts_s))
        for level in self.levels_c:
            n_ramp = int(math.ceil(abs(level - current) / step))
            ref.extend(np.linspace(current, level, n_ramp + 1)[1:].tolist())
            ref.extend([float(level)] * n_hold)
            current = float(level)
        return np.asarray(ref)

    def n_samples(self, ambient_c: float) -> int:
        """Number of sample periods of the run."""
        return int(self.reference_c(ambient_c).size)


#: The design of the shipped ROM's identification run: 23 -> 190 C and back down in steps.
IDENTIFICATION_DESIGN = ExcitationDesign(levels_c=(70.0, 120.0, 95.0, 150.0, 190.0, 165.0, 135.0), hold_s=14000.0)
#: A different staircase (and a different seed) for choosing the orders on held-out data.
VALIDATION_DESIGN = ExcitationDesign(levels_c=(90.0, 140.0, 180.0, 120.0), hold_s=12000.0)


def perturbation_sequence(design: ExcitationDesign, n_samples: int, n_inputs: int,
                          rng: np.random.Generator) -> NDArray[np.float64]:
    """Multi-level pseudo-random perturbation, duty, shape (n_samples, n_inputs).

    Each input independently holds a level drawn uniformly from
    ``design.perturbation_levels`` (times the amplitude) for a random whole
    number of samples in [min_hold_samples, max_hold_samples].
    """
    levels = np.asarray(design.perturbation_levels, dtype=float) * design.perturbation_amplitude
    out = np.empty((n_samples, n_inputs))
    for j in range(n_inputs):
        k = 0
        while k < n_samples:
            run = int(rng.integers(design.min_hold_samples, design.max_hold_samples + 1))
            out[k:k + run, j] = levels[int(rng.integers(levels.size))]
            k += run
    return out


@dataclass(frozen=True)
class IdentificationData:
    """One recorded excitation run, sampled every Ts.

    Attributes
    ----------
    y_c : (N+1, n_outputs) readings at samples 0..N, C.
    y_true_c : (N+1, n_outputs) noiseless tip temperatures, C.
    u : (N, n_inputs) duties applied over [k Ts, (k+1) Ts), 0..1.
    reference_c : (N,) level reference the common-mode duty followed, C.
    ambient_c : ambient temperature of the run, C.
    Ts_s : sample period, s.
    seed : seed of the excitation (the plant noise seed is ``plant_seed``).
    plant_seed : seed of the plant's sensor noise.
    design : the design, as a plain dict.
    plant : description of the plant settings (resolution, convection).
    """

    y_c: NDArray[np.float64]
    y_true_c: NDArray[np.float64]
    u: NDArray[np.float64]
    reference_c: NDArray[np.float64]
    ambient_c: float
    Ts_s: float
    seed: int
    plant_seed: int
    design: dict[str, Any] = field(default_factory=dict)
    plant: dict[str, Any] = field(default_factory=dict)

    @property
    def y_rise_k(self) -> NDArray[np.float64]:
        """Readings as rises above ambient, K."""
        return self.y_c - self.ambient_c

    @property
    def n_samples(self) -> int:
        """Number of sample periods N."""
        return int(self.u.shape[0])

    def summary(self) -> dict[str, Any]:
        """JSON-serializable description (no arrays) for the ROM metadata."""
        return {
            "seed": self.seed, "plant_seed": self.plant_seed, "Ts_s": self.Ts_s,
            "ambient_c": self.ambient_c, "n_samples": self.n_samples,
            "duration_s": self.n_samples * self.Ts_s,
            "range_c": [float(np.min(self.y_c)), float(np.max(self.y_c))],
            "design": self.design, "plant": self.plant,
        }


def run_excitation(plant: ThermalPlant, design: ExcitationDesign, *, seed: int,
                   control_indices: list[int] | None = None,
                   progress: Callable[[int, int], None] | None = None,
                   on_sample: Callable[[ThermalPlant], None] | None = None) -> IdentificationData:
    """Run ``plant`` under ``design`` and record readings and duties every Ts.

    Parameters
    ----------
    plant : the plant, at its initial state (normally ambient).
    design : the excitation design.
    seed : seed of the pseudo-random perturbation (recorded in the data set).
    control_indices : channels whose mean the common-mode PI follows (default: the mold's control sensors).
    progress : called as ``progress(k, N)`` after each sample.
    on_sample : called with the plant at each recorded sample (the initial one and after every
        step), e.g. to record more of its state than the readings (the cavity surface field).

    Returns
    -------
    IdentificationData
    """
    rng = np.random.default_rng(seed)
    ctrl = list(plant.mold.control_indices if control_indices is None else control_indices)
    ref = design.reference_c(plant.ambient_c)
    n = ref.size
    pert = perturbation_sequence(design, n, plant.n_heaters, rng)
    ys = [plant.readings()]
    ytrue = [plant.true_sensor_temperatures()]
    if on_sample is not None:
        on_sample(plant)
    us = np.empty((n, plant.n_heaters))
    integral = 0.0
    for k in range(n):
        err = float(ref[k] - np.mean(ys[-1][ctrl]))
        base_unclipped = design.kp_per_k * err + design.ki_per_k_s * integral
        base = min(max(base_unclipped, 0.0), design.max_base_duty)
        if base == base_unclipped:  # conditional integration: no wind-up while saturated
            integral += err * design.Ts_s
        us[k] = np.clip(base + pert[k], 0.0, 1.0)
        plant.step(us[k], design.Ts_s)
        ys.append(plant.readings())
        ytrue.append(plant.true_sensor_temperatures())
        if on_sample is not None:
            on_sample(plant)
        if progress is not None:
            progress(k + 1, n)
    s = plant.settings
    return IdentificationData(
        y_c=np.asarray(ys), y_true_c=np.asarray(ytrue), u=us, reference_c=ref,
        ambient_c=float(plant.ambient_c), Ts_s=design.Ts_s, seed=int(seed), plant_seed=int(s.seed),
        design={k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(design).items()},
        plant={"resolution": str(s.resolution), "convection": s.convection},
    )
