"""Tests of scatterscan.physics."""
