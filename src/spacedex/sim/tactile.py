"""Fingertip tactile sensing: 5 fingers × 4 taxels × 3-axis force, and the paper's 60 → 5 reduction.

Each taxel is its own small box geom on the fingertip pad, so a contact's geom id tells which
taxel it presses; no point-in-box test is needed. MuJoCo's ``contact`` sensor reports forces in
the world frame with a sign that depends on geom order, so the forces are read per contact with
``mj_contactForce`` and rotated into each taxel's frame here.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from spacedex.sim.robot import FINGERS, TAXELS_PER_FINGER

N_FINGERS = len(FINGERS)
RAW_DIM = N_FINGERS * TAXELS_PER_FINGER * 3  # 60
REDUCED_DIM = N_FINGERS  # 5


def reduce_tactile(raw: np.ndarray) -> np.ndarray:
    """The paper's reduction: L2 norm of each taxel's 3 axes, then the mean over a finger's 4 taxels.

    ``raw`` has shape (..., 60) ordered finger-major, taxel, (normal, shear_along, shear_across);
    the result has shape (..., 5) ordered thumb, index, middle, ring, little.
    """
    raw = np.asarray(raw)
    if raw.shape[-1] != RAW_DIM:
        raise ValueError(f"tactile raw must have last dimension {RAW_DIM}, got shape {raw.shape}")
    per_taxel = raw.reshape(*raw.shape[:-1], N_FINGERS, TAXELS_PER_FINGER, 3)
    return np.linalg.norm(per_taxel, axis=-1).mean(axis=-1)


@dataclasses.dataclass(frozen=True)
class TactileReading:
    raw: np.ndarray  # (60,) measured: noise, saturation and quantisation applied
    reduced: np.ndarray  # (5,) reduce_tactile(raw)
    saturated: np.ndarray  # (5,) bool: some taxel of that finger hit the saturation limit
    true_raw: np.ndarray  # (60,) ideal force before the sensor model, for analysis only


class TactileSensor:
    """Reads taxel forces from the current contacts and applies the Hall-sensor model."""

    def __init__(
        self,
        model: mujoco.MjModel,
        taxel_geoms: np.ndarray,
        taxel_sites: np.ndarray,
        *,
        resolution_n: float,
        saturation_n: float,
        noise_n: float = 0.0,
    ) -> None:
        self.model = model
        self.taxel_sites = np.asarray(taxel_sites).reshape(-1)
        self.resolution_n = resolution_n
        self.saturation_n = saturation_n
        self.noise_n = noise_n
        # geom id -> flat taxel index, -1 for geoms that are not taxels
        self._taxel_of_geom = np.full(model.ngeom, -1, dtype=np.int64)
        self._taxel_of_geom[np.asarray(taxel_geoms).reshape(-1)] = np.arange(self.taxel_sites.size)
        self._f6 = np.zeros(6)

    def true_forces(self, data: mujoco.MjData) -> np.ndarray:
        """(20, 3) force pressing on each taxel in its own frame: (normal, along, across), N."""
        out = np.zeros((self.taxel_sites.size, 3))
        n = data.ncon
        if n == 0:
            return out
        geom = data.contact.geom[:n]
        tax = self._taxel_of_geom[geom]  # (n, 2)
        for i in np.flatnonzero((tax >= 0).any(axis=1)):
            mujoco.mj_contactForce(self.model, data, int(i), self._f6)
            frame = data.contact.frame[i].reshape(3, 3)
            # Contact-frame force is what geom1 exerts on geom2 along a normal from geom1 to geom2.
            f_world = frame.T @ self._f6[:3]
            for side, sign in ((0, -1.0), (1, 1.0)):
                k = tax[i, side]
                if k < 0:
                    continue
                rot = data.site_xmat[self.taxel_sites[k]].reshape(3, 3)
                f_local = rot.T @ (sign * f_world)
                # A press pushes the pad inwards (against its outward +x normal): report it positive.
                out[k] += (-f_local[0], f_local[2], f_local[1])
        return out

    def read(self, data: mujoco.MjData, rng: np.random.Generator | None = None) -> TactileReading:
        true = self.true_forces(data)
        measured = true.copy()
        if self.noise_n > 0 and rng is not None:
            measured += rng.normal(0.0, self.noise_n, size=measured.shape)
        saturated_taxel = np.linalg.norm(true, axis=-1) >= self.saturation_n
        if self.resolution_n > 0:
            measured = np.round(measured / self.resolution_n) * self.resolution_n
        measured = np.clip(measured, -self.saturation_n, self.saturation_n)
        measured[:, 0] = np.maximum(measured[:, 0], 0.0)  # a Hall taxel cannot read a pull
        raw = measured.reshape(-1).astype(np.float32)
        return TactileReading(
            raw=raw,
            reduced=reduce_tactile(raw).astype(np.float32),
            saturated=saturated_taxel.reshape(N_FINGERS, TAXELS_PER_FINGER).any(axis=1),
            true_raw=true.reshape(-1).astype(np.float32),
        )
