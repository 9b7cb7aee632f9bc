"""Re-schedule a comfort controller's Df (and slow gain): Df(rho_j) = Df_old(rho_j) *
(a' + b' rho_j) / (a + b rho_j), (a', b') the least-squares fit of rho (a + b rho) = 1 on
[lo, hi] (design.comfort.rho_schedule).  python research/refit.py SRC LO HI DST [EPS OM22]"""

import sys
from dataclasses import replace

import numpy as np
from can_hil.design.comfort import rho_schedule

from can_hil.control.controller import Trigger, load

src, lo, hi, dst = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
c = load(src)
a0, b0 = rho_schedule()
a1, b1 = rho_schedule((lo, hi))
vs = tuple(replace(v, Df=v.Df * (a1 + b1 * v.rho) / (a0 + b0 * v.rho)) for v in c.vertices)
c = replace(c, vertices=vs, name=dst.split("/")[-1][:-5])
if len(sys.argv) > 5:
    eps, om = float(sys.argv[5]), float(sys.argv[6])
    c = replace(c, trigger=Trigger(eps, np.diag([1.0, om])))
    c.extra["comfort_design"]["eps"] = eps
    c.extra["comfort_design"]["Omega"] = np.diag([1.0, om]).tolist()
c.extra["comfort_design"]["rho_fit"] = [lo, hi]
c.save(dst)
rr = np.array([0.2, 0.4, 0.6, 0.62, 0.75, 0.9, 1.0])
print(dst, "delivered gain", np.round(rr * (a1 + b1 * rr), 3).tolist())
