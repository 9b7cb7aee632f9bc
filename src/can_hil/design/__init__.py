"""Offline design and certification of the retarded DOFC.

Rooms, lower first (a module imports only from its own room or a lower one):

- top level: the design settings (`settings`), the closed loop at a fixed rho
  (`closed_loop`), the delay model (`pade`) and the H-infinity references (`hinf`);
- `solver/`: the SDP and LMI plumbing (`sdp`, `lmiform`, `lmisolve`);
- `certify/`: certificates of a GIVEN controller (Theorem 1, Wirtinger, the sampled loop);
- `synthesis/`: designs of a controller (Theorem 2, the comfort H2 design, the ride limit).
"""
