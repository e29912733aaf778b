"""Tests of scatterscan.simulate."""
