"""PiCo's own plugins: canonicalization stages, losses and active policies."""
