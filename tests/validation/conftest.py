"""Fixtures of the validation tests: Mitsuba, loaded once per session or skipped with the reason."""

import sys
from pathlib import Path

import pytest

# the helpers beside this file (mitsuba_scene.py), importable in any pytest import mode
sys.path.insert(0, str(Path(__file__).resolve().parent))

import mitsuba_scene as ms  # noqa: E402


@pytest.fixture(scope="session")
def mi():
    """The ``mitsuba`` module (variant ``llvm_ad_mono``, LLVM 19), or a skip."""
    try:
        return ms.load_mitsuba()
    except ms.MitsubaUnavailable as exc:
        pytest.skip(str(exc))
