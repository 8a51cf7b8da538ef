"""Physical constants, written once. SI units."""

#: Standard gravity (m/s^2), as PX4's CONSTANTS_ONE_G.
G_M_S2 = 9.80665

#: Air density at ISA sea level (kg/m^3).
RHO_AIR_KG_M3 = 1.225
