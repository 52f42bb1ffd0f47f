"""Tests of the GAP9 / NINA half of the protocol library."""
