"""Bit-exact numpy model of the GAP9's semantic Monte Carlo localization, map tooling and
the ground-side detector. Knows nothing of links or recordings."""
