"""The SDP and LMI plumbing shared by synthesis and certification: the cvxpy machinery
of Theorems 1 and 2 (`sdp`), the certificate's LMI data structure (`lmiform`) and its
structured interior-point solver (`lmisolve`)."""
