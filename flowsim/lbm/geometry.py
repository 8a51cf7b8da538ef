"""Voxelising flowsim scenes (and obstacles) onto a lattice box.

A :class:`Box` is an axis-aligned block of cells in world ENU: ``origin_enu_m``
is the corner of cell (0, 0, 0) (its low faces), cell centres sit at
``origin + (i + 1/2) dx``. Solid cells are found on the box *with* its ghost
layer, so that a wall lying on a domain face becomes the ghost layer itself
(halfway bounce-back then puts the wall exactly on the face).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightcore.scenes import Scene


@dataclass(frozen=True)
class Box:
    origin_enu_m: tuple[float, float, float]
    shape: tuple[int, int, int]
    dx_m: float

    def centres(self, padded: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell-centre coordinates along x, y, z (1-D arrays, ENU m)."""
        off = -1 if padded else 0
        return tuple(
            self.origin_enu_m[a] + (np.arange(self.shape[a] + (2 if padded else 0)) + off + 0.5) * self.dx_m
            for a in range(3)
        )

    def cell_of(self, p_enu_m) -> np.ndarray:
        """Fractional cell coordinates of a point (cell centres at integers)."""
        return (np.asarray(p_enu_m, dtype=float) - np.asarray(self.origin_enu_m)) / self.dx_m - 0.5

    @property
    def extent_m(self) -> tuple[float, float, float]:
        return tuple(n * self.dx_m for n in self.shape)


def scene_solid(scene: Scene, box: Box) -> np.ndarray:
    """Solid mask on the padded box (shape + 2): below the ground, above the
    ceiling, outside the duct."""
    x, y, z = box.centres(padded=True)
    Y, Z = np.meshgrid(y, z, indexing="ij")
    solid_yz = np.zeros(Y.shape, dtype=bool)
    if scene.ground_z_m is not None:
        solid_yz |= Z < scene.ground_z_m
    if scene.ceiling_z_m is not None:
        solid_yz |= Z > scene.ceiling_z_m
    if scene.duct is not None:
        d = scene.duct
        dy, dz = Y - d.y_c_m, Z - d.z_c_m
        if d.shape == "round":
            solid_yz |= np.hypot(dy, dz) > d.half_width_m
        else:
            solid_yz |= (np.abs(dy) > d.half_width_m) | (np.abs(dz) > d.half_height_m)
    return np.broadcast_to(solid_yz[None, :, :], (len(x),) + solid_yz.shape).copy()


def box_solid(box: Box, lo_enu_m, hi_enu_m, padded: bool = False) -> np.ndarray:
    """Cells whose centre lies inside the axis-aligned block [lo, hi]."""
    x, y, z = box.centres(padded=padded)
    inside = [(c >= lo) & (c <= hi) for c, lo, hi in zip((x, y, z), lo_enu_m, hi_enu_m)]
    return inside[0][:, None, None] & inside[1][None, :, None] & inside[2][None, None, :]


def face_kinds(solid_pad: np.ndarray, wall: str = "wall") -> dict[str, str]:
    """Domain faces: ``wall`` (a kind of :class:`~flowsim.lbm.solver.LBMSolver`
    wall: ``"wall"``, ``"slip"`` or ``"wall-function"``) where the ghost layer
    is entirely solid (a flat floor, ceiling or duct side on the face), else
    ``"open"`` (a pressure outlet; its solid ghost cells stay no-slip walls)."""
    kinds = {}
    for a, axis in enumerate("xyz"):
        for side, idx in (("-", 0), ("+", -1)):
            ghost = np.take(solid_pad, idx, axis=a)
            kinds[axis + side] = wall if ghost.all() else "open"
    return kinds


def roma_kernel(r) -> np.ndarray:
    """Roma, Peskin & Berger's 3-point regularised delta (J. Comput. Phys.
    153:509, 1999), r in cells: sum_j phi(r - j) = 1, sum_j (r - j) phi = 0
    and sum_j phi(r - j)^2 = 1/2 wherever the point lies between cells."""
    r = np.abs(np.asarray(r, dtype=float))
    inner = (1.0 + np.sqrt(np.clip(1.0 - 3.0 * r * r, 0.0, None))) / 3.0
    outer = (5.0 - 3.0 * r - np.sqrt(np.clip(1.0 - 3.0 * (1.0 - r) ** 2, 0.0, None))) / 6.0
    return np.where(r <= 0.5, inner, np.where(r <= 1.5, outer, 0.0))


def disk_weights(box: Box, centre_enu_m, radius_m: float, sub: int = 8):
    """Cells and weights of a horizontal actuator disk (normal ENU z).

    In-plane weights are the fraction of each cell's footprint inside the
    disk (sub x sub samples). Vertically the disk is spread over the two or
    three cell layers around its height by Roma's 3-point kernel
    (:func:`roma_kernel`). The disk samples its inflow with the same weights
    it spreads its force with, so the share of its own forcing it sees goes
    with sum(w_z^2); this kernel keeps that at 1/2 wherever the disk lies
    between cell centres. (The linear split used before gave 1 for a disk on
    a cell centre and 1/2 for one midway: the P600 in free air gave 31.0 N
    on a centre and 32.5 N midway, with 5.56 vs 5.38 m/s inflow; ground-effect
    ratios then compared disks placed differently.) Midway it is the same
    50/50 split as before. Returns (cells (n, 3) int indices into the
    unpadded box, weights (n,) summing to pi R^2 / dx^2)."""
    c = box.cell_of(centre_enu_m)
    dx = box.dx_m
    r_cells = radius_m / dx
    i0, i1 = int(math.floor(c[0] - r_cells)) - 1, int(math.ceil(c[0] + r_cells)) + 1
    j0, j1 = int(math.floor(c[1] - r_cells)) - 1, int(math.ceil(c[1] + r_cells)) + 1
    s = (np.arange(sub) + 0.5) / sub - 0.5
    cells, weights = [], []
    k0 = int(math.floor(c[2]))
    layers = [(k, float(roma_kernel(k - c[2]))) for k in range(k0 - 1, k0 + 3)]
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            px = (i + s[:, None] - c[0])
            py = (j + s[None, :] - c[1])
            frac = float(((px * px + py * py) <= r_cells * r_cells).mean())
            if frac <= 0:
                continue
            for k, wz in layers:
                if wz > 1e-9:
                    cells.append((i, j, k))
                    weights.append(frac * wz)
    cells = np.array(cells, dtype=np.int64)
    weights = np.array(weights)
    inside = ((cells >= 0) & (cells < np.array(box.shape))).all(axis=1)
    if not inside.all():
        raise ValueError(f"actuator disk at {tuple(centre_enu_m)} m leaves the lattice box")
    # exact area normalisation (the sampling is accurate to ~1 %)
    weights *= math.pi * r_cells**2 / weights.sum()
    return cells, weights
