"""Scenes: the solid geometry a vehicle flies in, as data.

World frame ENU, z up, metres. A scene holds at most a ground plane, a
ceiling plane and one straight duct along the world x axis (a round pipe or a
rectangular culvert). Residual models (analytic, LBM-derived, live LBM) read
the geometry through :meth:`Scene.clearances`, so one model serves every
scene and a flight can switch scenes mid-air.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Duct:
    """A straight duct along world x.

    ``shape`` is ``"round"`` (radius ``half_width_m`` about the axis
    ``(y_c, z_c)``) or ``"box"`` (half width ``half_width_m`` in y and half
    height ``half_height_m`` in z about the same axis).
    """

    shape: str
    y_c_m: float
    z_c_m: float
    half_width_m: float
    half_height_m: float | None = None  # box only

    def __post_init__(self) -> None:
        if self.shape not in ("round", "box"):
            raise ValueError(f"duct shape must be 'round' or 'box', not {self.shape!r}")
        if self.shape == "box" and self.half_height_m is None:
            raise ValueError("a box duct needs half_height_m")

    def clearances(self, y: float, z: float) -> tuple[float, float, float]:
        """Distances (down to the wall, up to the wall, sideways to the wall).

        Negative or zero means the point is in or outside the wall.
        """
        dy = y - self.y_c_m
        dz = z - self.z_c_m
        if self.shape == "box":
            hh = self.half_height_m
            return (hh + dz, hh - dz, self.half_width_m - abs(dy))
        r = self.half_width_m
        if abs(dy) >= r:
            return (0.0, 0.0, 0.0)
        chord = math.sqrt(r * r - dy * dy)
        # sqrt of the sum, not math.hypot: the compiled twin (flowsim._kernels) can do the same arithmetic
        side = r - math.sqrt(dy * dy + dz * dz)
        return (chord + dz, chord - dz, side)


@dataclass(frozen=True)
class Scene:
    """Geometry plus the altitude band a trajectory may use in it."""

    name: str
    description: str
    ground_z_m: float | None = 0.0
    ceiling_z_m: float | None = None
    duct: Duct | None = None
    # Altitude band (vehicle centre of mass, ENU z) that trajectories use.
    z_min_m: float = 1.0
    z_max_m: float = 10.0
    start_enu_m: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))

    def clearances(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """(height above the nearest floor, depth below the nearest roof,
        distance to the nearest side wall) of a point, in metres; ``inf``
        where there is no such surface."""
        down = up = side = math.inf
        if self.ground_z_m is not None:
            down = z - self.ground_z_m
        if self.ceiling_z_m is not None:
            up = self.ceiling_z_m - z
        if self.duct is not None:
            d_down, d_up, d_side = self.duct.clearances(y, z)
            down = min(down, d_down)
            up = min(up, d_up)
            side = min(side, d_side)
        return down, up, side

    @property
    def floor_z_m(self) -> float:
        """Height of the surface the vehicle stands on at the start."""
        down, _, _ = self.clearances(*self.start_enu_m)
        return self.start_enu_m[2] - down if math.isfinite(down) else 0.0


SCENES: dict[str, Scene] = {
    s.name: s
    for s in (
        Scene(
            "open",
            "high-altitude free air: a ground plane far below the flight band",
            ground_z_m=0.0,
            z_min_m=5.0,
            z_max_m=16.0,
        ),
        Scene(
            "ground",
            "low altitude over a ground plane (ground effect)",
            ground_z_m=0.0,
            z_min_m=0.30,
            z_max_m=2.5,
        ),
        Scene(
            "ceiling",
            "under a ceiling 3.0 m above the ground (ceiling suction)",
            ground_z_m=0.0,
            ceiling_z_m=3.0,
            z_min_m=1.2,
            z_max_m=2.55,
        ),
        Scene(
            "duct",
            "inside a round pipe of 2.4 m diameter lying on the ground",
            ground_z_m=0.0,
            duct=Duct("round", y_c_m=0.0, z_c_m=1.2, half_width_m=1.2),
            z_min_m=0.45,
            z_max_m=1.95,
        ),
        Scene(
            "confined",
            "ground plane plus a box culvert 2.4 m wide and 2.6 m high over it "
            "(the paper's closed-loop scene)",
            ground_z_m=0.0,
            duct=Duct("box", y_c_m=0.0, z_c_m=1.3, half_width_m=1.2, half_height_m=1.3),
            z_min_m=0.30,
            z_max_m=2.15,
        ),
        Scene(
            "low-culvert",
            "ground plane plus a low box culvert 2.4 m wide and 1.3 m high over it "
            "(cluttered: ground effect and roof suction at once; the adaptation scene)",
            ground_z_m=0.0,
            duct=Duct("box", y_c_m=0.0, z_c_m=0.65, half_width_m=1.2, half_height_m=0.65),
            # the top of the band keeps the rotor plane (0.06 m above the
            # centre of mass) 0.35 m under the roof: there the reduced model's
            # roof suction grows with height by 10.7 N/m, closer (14.6 N/m at
            # 0.30 m) by more than the position loop's stiffness (about 13 N/m)
            z_min_m=0.30,
            z_max_m=0.89,
        ),
    )
}


def get_scene(name: str) -> Scene:
    try:
        return SCENES[name]
    except KeyError:
        raise ValueError(
            f"unknown scene {name!r}; choose one of {', '.join(SCENES)}"
        ) from None
