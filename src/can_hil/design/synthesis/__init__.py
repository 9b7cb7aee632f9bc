"""Designs of the retarded DOFC: Theorem 2 (`theorem2`, `synthesize`), the comfort H2
design (`comfort`) and the delay-limited comfort optimum on ISO 8608 roads (`ridelimit`)."""
