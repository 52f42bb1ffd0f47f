"""Tests of the bit-exact onboard MCL model (onboard_model/)."""
