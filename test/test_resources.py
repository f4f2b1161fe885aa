"""Tests for locating and resolving the package's configuration files."""

from pathlib import Path
import sys

from ofc_robot import resources
import pytest


def _repo_root():
    """
    Return the root of the source checkout holding this test.

    Returns
    -------
    pathlib.Path
        The repository root.

    """
    return Path(__file__).resolve().parent.parent


def _make_configs(directory):
    """
    Write a few small configuration files into a directory.

    Parameters
    ----------
    directory : pathlib.Path
        Where to write the files.

    Returns
    -------
    pathlib.Path
        The same directory.

    """
    directory.mkdir(parents=True, exist_ok=True)
    (directory / 'paper_1.yaml').write_text('name: paper_1\n')
    (directory / 'paper_2.yml').write_text('name: paper_2\n')
    (directory / 'fastdds.xml').write_text('<profiles/>\n')
    (directory / 'notes.txt').write_text('not a configuration\n')
    return directory


def _raise_not_found(name):
    """
    Stand in for get_package_share_directory when the package is not indexed.

    Parameters
    ----------
    name : str
        The package name.

    Raises
    ------
    ament_index_python.packages.PackageNotFoundError
        Always.

    """
    from ament_index_python.packages import PackageNotFoundError
    raise PackageNotFoundError(name)


def test_source_config_dir_is_repo_config():
    assert resources.source_config_dir() == _repo_root() / 'config'
    assert resources.source_config_dir().is_dir()


def test_config_dir_falls_back_to_checkout_without_ament_index(monkeypatch):
    monkeypatch.setitem(sys.modules, 'ament_index_python.packages', None)
    assert resources.config_dir() == _repo_root() / 'config'


def test_config_dir_falls_back_when_package_not_indexed(monkeypatch):
    packages = pytest.importorskip('ament_index_python.packages')
    monkeypatch.setattr(packages, 'get_package_share_directory', _raise_not_found)
    assert resources.config_dir() == _repo_root() / 'config'


def test_config_dir_falls_back_without_ament_prefix_path(monkeypatch):
    pytest.importorskip('ament_index_python.packages')
    monkeypatch.delenv('AMENT_PREFIX_PATH', raising=False)
    assert resources.config_dir() == _repo_root() / 'config'


def test_config_dir_prefers_installed_share(monkeypatch, tmp_path):
    packages = pytest.importorskip('ament_index_python.packages')
    share = tmp_path / 'share' / 'ofc'
    _make_configs(share / 'config')
    monkeypatch.setattr(packages, 'get_package_share_directory', lambda name: str(share))
    assert resources.config_dir() == share / 'config'
    assert resources.resolve_config('paper_1') == share / 'config' / 'paper_1.yaml'


def test_config_dir_ignores_share_without_config(monkeypatch, tmp_path):
    packages = pytest.importorskip('ament_index_python.packages')
    monkeypatch.setattr(packages, 'get_package_share_directory', lambda name: str(tmp_path))
    assert resources.config_dir() == _repo_root() / 'config'


def test_resolve_existing_path_is_returned_as_is(tmp_path, monkeypatch):
    config = tmp_path / 'custom.yaml'
    config.write_text('a: 1\n')
    assert resources.resolve_config(config) == config
    assert resources.resolve_config(str(config)) == config
    monkeypatch.chdir(tmp_path)
    assert resources.resolve_config('custom.yaml') == Path('custom.yaml')


@pytest.mark.parametrize('name, expected', [
    ('paper_1', 'paper_1.yaml'),
    ('paper_1.yaml', 'paper_1.yaml'),
    ('paper-1', 'paper_1.yaml'),
    ('paper_2', 'paper_2.yml'),
    ('fastdds.xml', 'fastdds.xml'),
])
def test_resolve_bare_name(tmp_path, monkeypatch, name, expected):
    directory = _make_configs(tmp_path / 'config')
    monkeypatch.chdir(tmp_path)
    found = resources.resolve_config(name, search_dir=directory)
    assert isinstance(found, Path)
    assert found == directory / expected


def test_resolve_bare_name_uses_config_dir(tmp_path, monkeypatch):
    directory = _make_configs(tmp_path / 'config')
    monkeypatch.setattr(resources, 'config_dir', lambda: directory)
    assert resources.resolve_config('paper_1') == directory / 'paper_1.yaml'


def test_resolve_unknown_name_lists_available(tmp_path):
    directory = _make_configs(tmp_path / 'config')
    with pytest.raises(FileNotFoundError) as info:
        resources.resolve_config('paper_9', search_dir=directory)
    message = str(info.value)
    assert 'paper_9' in message
    assert 'paper_1.yaml' in message
    assert 'paper_2.yml' in message
    assert 'fastdds.xml' in message
    assert 'notes.txt' not in message


def test_resolve_missing_path_with_directory_is_not_looked_up(tmp_path):
    directory = _make_configs(tmp_path / 'config')
    with pytest.raises(FileNotFoundError):
        resources.resolve_config('elsewhere/paper_1.yaml', search_dir=directory)


def test_resolve_in_missing_directory(tmp_path):
    with pytest.raises(FileNotFoundError) as info:
        resources.resolve_config('paper_1', search_dir=tmp_path / 'absent')
    assert 'available: none' in str(info.value)


def test_every_shipped_config_resolves_by_name():
    for name in resources.available_configs():
        path = resources.resolve_config(name)
        assert path == resources.config_dir() / name
        assert path.is_file()
        if path.suffix == '.yaml':
            assert resources.resolve_config(path.stem) == path
