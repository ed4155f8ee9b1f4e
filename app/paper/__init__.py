"""The paper's simulation results, reproduced: one module per figure (its runs, numbers, plot, report rows).

fig4.py   Fig. 4: the torus unaware (snaps) and aware; holding a point
fig5.py   Fig. 5: S over the relative tip angles at each snap
fig6.py   Fig. 6: φ_s (eq 24)
fig7.py   Fig. 7: thresholds S*
fig8.py   Fig. 8: σ_C along the torus, maximised and minimised
fig9.py   Fig. 9: regulation with α_C switching
sec42.py  §4.2 (simulated): σ_C on the Table 4 robot
sec42_load.py  §4.2 hardware experiment (simulated): a 50 g mass on the tip, exact loaded deflection
reproduce.py  runs them all → PNGs, results.json, report.md;  common.py, plotting.py  what they share
"""

from .reproduce import reproduce

__all__ = ["reproduce"]
