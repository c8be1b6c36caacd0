# Plant parameters of Rhein & Messnarz, Table 1 (SI units).
# m: mass [kg]; tau: thrust lag time constant [s]; zeta: vertical damping [kg/s];
# tmax: thrust at full command (Tc = 1) [N]; g: gravity [m/s^2].
plant:
  g: 9.81
  nominal: {m: 1.7, tau: 0.0487, zeta: 0.4286, tmax: 43.5417}
  min:     {m: 1.65, tau: 0.01, zeta: 0.2395, tmax: 41.9049}
  max:     {m: 2.45, tau: 0.1192, zeta: 0.6176, tmax: 45.1786}
