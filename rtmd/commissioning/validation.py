"""Step (d): held-out validation, the shipped ROM against the commissioned one, per channel.

Each model is judged as it would be used on this mold: its ARX coefficients
(Eq. ARX_eq) and the levels it assumes (the reading at zero rise: the shipped
ROM knows only the mold file's ambient; the commissioned one has the fitted
ambient plus each channel's offset). On every held-out segment:

- free run: the model from the segment's first lag+1 measured samples on the
  measured duties to the end of the segment, against the readings;
- one step: each sample predicted from the measured past (Eq. ARX_eq with
  measured outputs), against the readings.

Both are RMS over the held-out samples, per fitted channel and overall, in K.
The readings are what a real mold has; they carry the sensors' noise
(~0.1 C) and offsets, which the commissioned model's levels include.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rtmd.commissioning.data import Segment
from rtmd.commissioning.greybox import fill_unmeasured, simulate_segment
from rtmd.model.arx import ArxModel

__all__ = ["ModelUnderTest", "ValidationTable", "validate_models"]


@dataclass(frozen=True)
class ModelUnderTest:
    """A model as used on the mold: ARX coefficients and the level of each channel at zero rise, C."""

    name: str
    arx: ArxModel
    levels_c: NDArray[np.float64]


@dataclass(frozen=True)
class ValidationTable:
    """Per-model, per-channel free-run and one-step RMS errors on the held-out data, K."""

    channels: tuple[str, ...]
    models: tuple[str, ...]
    free_run_rms_k: NDArray[np.float64]   # (n_models, n_channels)
    one_step_rms_k: NDArray[np.float64]
    free_run_overall_k: NDArray[np.float64]  # (n_models,)
    one_step_overall_k: NDArray[np.float64]
    n_samples: int

    def markdown(self) -> str:
        """The table as markdown: one row per channel, free-run and one-step per model."""
        head = "| channel | " + " | ".join(f"{m} free-run K | {m} one-step K" for m in self.models) + " |"
        lines = [head, "|---|" + "---|" * (2 * len(self.models))]
        for i, ch in enumerate(self.channels):
            cells = " | ".join(f"{self.free_run_rms_k[m, i]:.3f} | {self.one_step_rms_k[m, i]:.3f}"
                               for m in range(len(self.models)))
            lines.append(f"| {ch} | {cells} |")
        cells = " | ".join(f"**{self.free_run_overall_k[m]:.3f}** | **{self.one_step_overall_k[m]:.3f}**"
                           for m in range(len(self.models)))
        lines.append(f"| all | {cells} |")
        return "\n".join(lines)

    def as_dict(self) -> dict:
        """JSON-serializable figures."""
        return {"channels": list(self.channels), "models": list(self.models), "n_samples": self.n_samples,
                "free_run_rms_k": self.free_run_rms_k.tolist(), "one_step_rms_k": self.one_step_rms_k.tolist(),
                "free_run_overall_k": self.free_run_overall_k.tolist(),
                "one_step_overall_k": self.one_step_overall_k.tolist()}


def validate_models(models: Sequence[ModelUnderTest], held: Sequence[Segment], *, channel_ids: Sequence[str],
                    fitted: NDArray[np.bool_]) -> ValidationTable:
    """Free-run and one-step RMS of each model on the held-out segments (module docstring).

    Raises
    ------
    ValueError
        No held-out segment long enough for the models' lag.
    """
    fit_idx = np.flatnonzero(np.asarray(fitted, dtype=bool))
    lag = max(m.arx.lag for m in models)
    segs = [s for s in held if s.n_samples > lag + 1]
    if not segs:
        raise ValueError(f"validation: no held-out segment longer than {lag + 1} samples")
    fr = np.zeros((len(models), len(channel_ids)))
    os_ = np.zeros_like(fr)
    fr_all = np.zeros(len(models))
    os_all = np.zeros(len(models))
    n = 0
    for mi, m in enumerate(models):
        e_free, e_one = [], []
        for seg in segs:
            L = m.arx.lag
            free = simulate_segment(m.arx, Segment(seg.t_s, seg.readings_c, seg.duties, seg.phase, at_rest=False),
                                    m.levels_c)
            e_free.append((free[lag + 1:] - seg.readings_c[lag + 1:])[:, fit_idx])
            y = seg.readings_c - m.levels_c
            one = m.arx.predict_one_step(fill_unmeasured(y)[:-1], seg.duties)
            e_one.append((one[lag - L:] + m.levels_c - seg.readings_c[lag + 1:])[:, fit_idx])
        ef = np.vstack(e_free)
        eo = np.vstack(e_one)
        fr[mi, :] = np.nan
        os_[mi, :] = np.nan
        fr[mi, fit_idx] = np.sqrt(np.nanmean(ef ** 2, axis=0))
        os_[mi, fit_idx] = np.sqrt(np.nanmean(eo ** 2, axis=0))
        fr_all[mi] = float(np.sqrt(np.nanmean(ef ** 2)))
        os_all[mi] = float(np.sqrt(np.nanmean(eo ** 2)))
        n = ef.shape[0]
    return ValidationTable(channels=tuple(channel_ids[int(i)] for i in fit_idx), models=tuple(m.name for m in models),
                           free_run_rms_k=fr[:, fit_idx], one_step_rms_k=os_[:, fit_idx],
                           free_run_overall_k=fr_all, one_step_overall_k=os_all, n_samples=int(n))
