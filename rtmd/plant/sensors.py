"""Thermocouple model: first-order lag, Gaussian noise, quantisation, calibration offset."""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["ThermocoupleModel"]


class ThermocoupleModel:
    """Lagged, noisy, quantised readings of the true temperatures at the sensor tips (C).

    Parameters
    ----------
    n : number of channels.
    lag_s : first-order time constant, s (0: no lag).
    noise_sigma_c : standard deviation of the additive Gaussian noise, C.
    resolution_c : reporting step, C (0: no quantisation).
    offsets_c : calibration offset added to each channel, C.
    seed : seed of the noise generator (reproducible readings).
    """

    def __init__(self, n: int, *, lag_s: float, noise_sigma_c: float, resolution_c: float,
                 offsets_c: NDArray[np.float64] | None = None, seed: int = 0) -> None:
        self.n = n
        self.lag_s = float(lag_s)
        self.noise_sigma_c = float(noise_sigma_c)
        self.resolution_c = float(resolution_c)
        self.offsets_c = np.zeros(n) if offsets_c is None else np.asarray(offsets_c, dtype=float).copy()
        if self.offsets_c.shape != (n,):
            raise ValueError(f"sensor offsets must have length {n}, got {self.offsets_c.shape}")
        self._rng = np.random.default_rng(seed)
        self.lagged_c = np.zeros(n)

    def reset(self, true_c: NDArray[np.float64]) -> None:
        """Set the lag state to the given true temperatures (sensor in equilibrium)."""
        self.lagged_c = np.asarray(true_c, dtype=float).copy()

    def advance(self, true_c: NDArray[np.float64], dt_s: float) -> None:
        """Advance the lag over ``dt_s`` seconds towards ``true_c`` (exact for a held input)."""
        if self.lag_s <= 0:
            self.lagged_c = np.asarray(true_c, dtype=float).copy()
            return
        w = 1.0 - np.exp(-dt_s / self.lag_s)
        self.lagged_c = self.lagged_c + w * (np.asarray(true_c) - self.lagged_c)

    def read(self) -> NDArray[np.float64]:
        """One sample of all channels, C: lagged value + offset + noise, quantised."""
        y = self.lagged_c + self.offsets_c
        if self.noise_sigma_c > 0:
            y = y + self._rng.normal(0.0, self.noise_sigma_c, self.n)
        if self.resolution_c > 0:
            y = np.round(y / self.resolution_c) * self.resolution_c
        return y

    def get_state(self) -> dict:
        """Serializable state (lag and generator)."""
        return {"lagged_c": self.lagged_c.copy(), "rng": self._rng.bit_generator.state}

    def set_state(self, state: dict) -> None:
        """Restore a state from :meth:`get_state`."""
        self.lagged_c = np.asarray(state["lagged_c"], dtype=float).copy()
        self._rng.bit_generator.state = state["rng"]
