"""Check the docstrings of the whole tree (dot folders excluded) with ament_pep257."""

from pathlib import Path

from ament_pep257.main import main
import pytest


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257(monkeypatch):
    monkeypatch.chdir(Path(__file__).resolve().parent.parent)
    rc = main(argv=['.', 'test'])
    assert rc == 0, 'Found code style errors / warnings'
