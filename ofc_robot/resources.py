"""
Locate the configuration files shipped with the ofc package.

The YAML (and XML) configuration files live in ``config/`` at the root of the source
checkout.  A colcon install copies them to ``share/ofc/config``; ``pip install -e .``
installs no data files, so there the checkout itself is used.  This module never imports
rclpy.
"""

from pathlib import Path


def _share_config_dir():
    """
    Return ``share/ofc/config`` of an ament (colcon) install, if there is one.

    Returns
    -------
    pathlib.Path or None
        The installed configuration directory, or None when ament_index_python is
        missing, the package is not in the ament index, ``AMENT_PREFIX_PATH`` is unset,
        or the installed share directory holds no ``config`` folder.

    """
    try:
        from ament_index_python.packages import get_package_share_directory
    except ImportError:
        return None
    try:
        share = get_package_share_directory('ofc')
    except (LookupError, OSError, ValueError):
        # PackageNotFoundError is a LookupError; an unset AMENT_PREFIX_PATH is an OSError.
        return None
    path = Path(share) / 'config'
    return path if path.is_dir() else None


def source_config_dir():
    """
    Return ``config/`` of the checkout that this module was imported from.

    Returns
    -------
    pathlib.Path
        ``<repository root>/config``, found relative to this file (an editable install
        imports the module from the checkout).  The directory may not exist when the
        module was installed without its data files.

    """
    return Path(__file__).resolve().parent.parent / 'config'


def config_dir():
    """
    Return the directory holding the package's configuration files.

    The ament index is tried first, so that a colcon install uses its own
    ``share/ofc/config``; otherwise the ``config`` folder of the source checkout is used
    (``pip install -e .`` or running from the checkout).

    Returns
    -------
    pathlib.Path
        The configuration directory.

    """
    installed = _share_config_dir()
    if installed is not None:
        return installed
    return source_config_dir()


def available_configs(search_dir=None):
    """
    List the configuration files found in a configuration directory.

    Parameters
    ----------
    search_dir : str or pathlib.Path, optional
        Directory to list; :func:`config_dir` when omitted.

    Returns
    -------
    list of str
        Sorted file names ending in ``.yaml``, ``.yml`` or ``.xml``.

    """
    directory = Path(config_dir() if search_dir is None else search_dir)
    if not directory.is_dir():
        return []
    return sorted(
        entry.name for entry in directory.iterdir()
        if entry.is_file() and entry.suffix in ('.yaml', '.yml', '.xml'))


def resolve_config(name_or_path, search_dir=None):
    """
    Turn a configuration name or path into the path of an existing file.

    Parameters
    ----------
    name_or_path : str or os.PathLike
        Either the path of an existing file, returned as given, or a bare name such as
        ``paper_1`` or ``paper_1.yaml`` that is looked up in the configuration
        directory.  Without a suffix, ``.yaml`` and then ``.yml`` are tried, and a name
        spelled with hyphens (``paper-1``) also matches the file with underscores.
    search_dir : str or pathlib.Path, optional
        Directory to look bare names up in; :func:`config_dir` when omitted.

    Returns
    -------
    pathlib.Path
        The path of the configuration file.

    Raises
    ------
    FileNotFoundError
        If the path does not exist and no configuration of that name is found; the
        message lists the available names.

    """
    path = Path(name_or_path)
    if path.is_file():
        return path
    directory = Path(config_dir() if search_dir is None else search_dir)
    name = str(name_or_path)
    if path.name == name and name:
        stems = [name]
        if '-' in name:
            stems.append(name.replace('-', '_'))
        candidates = []
        for stem in stems:
            if Path(stem).suffix in ('.yaml', '.yml', '.xml'):
                candidates.append(stem)
            else:
                candidates.extend([stem + '.yaml', stem + '.yml'])
        for candidate in candidates:
            found = directory / candidate
            if found.is_file():
                return found
    available = available_configs(directory)
    listing = ', '.join(available) if available else 'none'
    raise FileNotFoundError(
        'no configuration file {!r}: not an existing path, nor a name in {} '
        '(available: {})'.format(name, directory, listing))
