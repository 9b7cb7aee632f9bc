"""Certificates of a given controller: Theorem 1 (`theorem1`), the Wirtinger and Jensen
LMIs over the rho range (`wirtinger`, `certproblem`, `certificate`), the sampled loop as
it runs (`sampled`, `sampled_interval`) and small test controllers (`examples`)."""
