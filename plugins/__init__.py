"""PiCo's own plugins: canonicalization stages, losses, active policies and closed-loop environments."""
