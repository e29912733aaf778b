"""``docs/python.md``'s examples run as written (doctests)."""

import doctest
from pathlib import Path

DOC = Path(__file__).resolve().parent.parent / "docs" / "python.md"


def test_python_docs_examples_run(tmp_path):
    res = doctest.testfile(str(DOC), module_relative=False, globs={"tmp": tmp_path},
                           optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert res.attempted > 20
    assert res.failed == 0
