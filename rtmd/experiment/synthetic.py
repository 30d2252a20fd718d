"""Lumped thermal-network ROMs in the project's state-space form, for controller tests and benchmarks.

A stand-in for the identified ROM with the same conventions (outputs = rises
above ambient in K at the mold's thermocouples, inputs = heater duties 0..1,
step Ts): one lumped node per thermocouple, each with a share of the steel's
heat capacity and of the loss conductance, coupled to the other nodes by a
conductance that decays with distance, and heated by each heater in
proportion to a softmax of minus its distance to the nodes (energy
conserving: a heater's full power reaches the nodes). The continuous model
C dT/dt = -L T + Bw u is discretised exactly (zero-order hold over Ts) into
an ARX model of order one (X = Y), with one random-walk perturbation per
output (Bp = I, K per step): X_m = [Y; P] (Eq. ROM_ss_eq_ext).

It is not the identified ROM (``rtmd.model.rom``); it only shares its shape,
its order of magnitude (247 kJ/K, ~8 W/K losses, 10.6 kW) and its conventions.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from rtmd.model.statespace import AugmentedModel, StateSpace
from rtmd.mold import Mold

__all__ = [
    "NetworkParameters",
    "network_statespace",
    "mold_distances",
    "synthetic_rom",
    "scaled_mold",
    "scaled_rom",
]


@dataclass(frozen=True)
class NetworkParameters:
    """Physical constants of the lumped network.

    Attributes
    ----------
    heat_capacity_j_k : total steel heat capacity, J/K (reference mold ~ 247 kJ/K).
    loss_w_k : total loss conductance to ambient, W/K.
    coupling_w_k : conductance between two nodes at zero distance, W/K.
    coupling_length_mm : decay length of the node coupling, mm.
    heater_length_mm : decay length of the heater-to-node distribution, mm.
    sample_time_s : Ts, s.
    """

    heat_capacity_j_k: float = 247_000.0
    loss_w_k: float = 8.0
    coupling_w_k: float = 40.0
    coupling_length_mm: float = 100.0
    heater_length_mm: float = 80.0
    sample_time_s: float = 200.0


def network_statespace(
    node_distance_mm: NDArray[np.float64],
    heater_distance_mm: NDArray[np.float64],
    rated_w: NDArray[np.float64],
    params: NetworkParameters,
    output_ids: tuple[str, ...],
    input_ids: tuple[str, ...],
) -> StateSpace:
    """Discretised lumped network as a first-order ARX :class:`StateSpace` (rises in K, duties 0..1).

    Parameters
    ----------
    node_distance_mm : (n_y, n_y) distances between nodes, mm.
    heater_distance_mm : (n_y, m) distance from each node to each heater, mm.
    rated_w : (m,) rated heater powers, W.
    """
    n_y, m = heater_distance_mm.shape
    cap = params.heat_capacity_j_k / n_y
    K = params.coupling_w_k * np.exp(-node_distance_mm / params.coupling_length_mm)
    np.fill_diagonal(K, 0.0)
    L = np.diag(K.sum(axis=1) + params.loss_w_k / n_y) - K
    w = np.exp(-heater_distance_mm / params.heater_length_mm)
    w /= w.sum(axis=0, keepdims=True)
    Ac = -L / cap
    Bc = (w * rated_w[None, :]) / cap
    big = np.zeros((n_y + m, n_y + m))
    big[:n_y, :n_y] = Ac
    big[:n_y, n_y:] = Bc
    Phi = scipy.linalg.expm(big * params.sample_time_s)
    A, B = Phi[:n_y, :n_y], Phi[:n_y, n_y:]
    return StateSpace(A=A, B=B, C=np.eye(n_y), Bp=np.eye(n_y), Ts_s=params.sample_time_s,
                      output_ids=output_ids, input_ids=input_ids)


def _sensor_xyz(mold: Mold) -> NDArray[np.float64]:
    depth = mold.thermocouples.depth_mm
    z_face = mold.cavity.z_mm
    return np.array([
        [t.x_mm, t.y_mm, z_face[1] + depth if t.face == "upper" else z_face[0] - depth]
        for t in mold.thermocouples.channels
    ])


def mold_distances(mold: Mold) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(node-node, node-heater) distances in mm for a mold's thermocouples and heaters.

    A cartridge's distance is to its bore axis (along y); a belt's is to its face plane.
    """
    s = _sensor_xyz(mold)
    node = np.linalg.norm(s[:, None, :] - s[None, :, :], axis=2)
    st = mold.steel
    face_coord = {"x-": (0, st.x_mm[0]), "x+": (0, st.x_mm[1]), "y-": (1, st.y_mm[0]), "y+": (1, st.y_mm[1])}
    cols = []
    for h in mold.heaters:
        if h.kind == "cartridge":
            assert h.x_mm is not None and h.z_mm is not None
            cols.append(np.hypot(s[:, 0] - h.x_mm, s[:, 2] - h.z_mm))
        else:
            assert h.face is not None
            axis, coord = face_coord[h.face]
            cols.append(np.abs(s[:, axis] - coord))
    return node, np.stack(cols, axis=1)


def synthetic_rom(mold: Mold, params: NetworkParameters | None = None) -> AugmentedModel:
    """The lumped-network ROM of ``mold`` in augmented form (Eq. ROM_ss_eq_ext)."""
    params = params or NetworkParameters()
    node, heat = mold_distances(mold)
    ss = network_statespace(node, heat, np.asarray(mold.rated_power_w), params,
                            tuple(mold.sensor_ids), tuple(mold.heater_ids))
    aug = ss.augmented()
    return AugmentedModel(A_m=aug.A_m, B_m=aug.B_m, C_m=aug.C_m, n_perturbations=aug.n_perturbations,
                          Ts_s=aug.Ts_s, output_ids=aug.output_ids, input_ids=aug.input_ids,
                          meta={"kind": "synthetic lumped network", "statespace": ss})


def scaled_mold(base: Mold, *, n_heaters: int, n_outputs: int, n_control: int, seed: int = 0) -> Mold:
    """A validated mold like ``base`` with ``n_heaters`` cartridges and ``n_outputs`` thermocouples.

    Cartridges (upper and lower blocks) come in mirror pairs through x = 0; thermocouples are
    placed at random in the cavity (first ``n_control`` are control sensors). For scale benchmarks.
    """
    if n_heaters % 4:
        raise ValueError("n_heaters must be a multiple of 4 (mirror pairs on two blocks)")
    rng = np.random.default_rng(seed)
    data = base.model_dump(mode="python")
    st, cav = base.steel, base.cavity
    per_half = n_heaters // 4
    x_max = st.x_mm[1] * 0.9
    xs = np.linspace(x_max / (2 * per_half), x_max, per_half)
    bore = (st.y_mm[0] * 0.9, st.y_mm[1] * 0.9)
    z_up = 0.5 * (st.upper_block_z_mm[0] + st.upper_block_z_mm[1]) * 0.5
    heaters = []
    rated = float(np.mean(base.rated_power_w))
    for block, z in (("u", z_up), ("l", -z_up)):
        for k, x in enumerate(xs):
            a, b = f"H{block}{k}m", f"H{block}{k}p"
            for hid, xx, partner in ((a, -x, b), (b, x, a)):
                heaters.append({"id": hid, "kind": "cartridge", "rated_w": rated, "x_mm": float(xx),
                                "z_mm": float(z), "y_mm": bore, "mirror": partner,
                                "face": None})
    channels = []
    for k in range(n_outputs):
        channels.append({
            "id": f"T{k + 1}", "role": "control" if k < n_control else "auxiliary",
            "face": "upper" if k % 2 == 0 else "lower",
            "x_mm": float(rng.uniform(*cav.x_mm)), "y_mm": float(rng.uniform(*cav.y_mm)),
        })
    data["heaters"] = heaters
    data["thermocouples"]["channels"] = channels
    data["name"] = f"{base.name}-scaled-{n_heaters}h-{n_outputs}y"
    return Mold.model_validate(data)


def scaled_rom(mold: Mold, params: NetworkParameters | None = None) -> AugmentedModel:
    """Lumped-network ROM of a (scaled) mold; same as :func:`synthetic_rom`."""
    return synthetic_rom(mold, params)
