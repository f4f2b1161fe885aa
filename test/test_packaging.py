"""
Packaging: package.xml names every dependency, the launch files name what exists, licensing.

The launch files cannot run here (no launch/launch_ros), so they are checked by reading them:
every executable is a console script of setup.py, every parameter file exists and is installed,
every parameter is one the node declares (the node is built with them), and every remapping
renames a topic that the node really has.
"""

import ast
import importlib
import inspect
from pathlib import Path
import re
import runpy
import sys
import xml.etree.ElementTree as ElementTree

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
PACKAGE = 'ofc'
# The package's own modules, and the test helpers that tests import from each other.
# The project's packages and the test folder's own modules and packages (test/programs).
OWN_PACKAGES = ({'ofc_robot', 'ofc_nodes'}
                | {p.stem for p in (REPO_ROOT / 'test').glob('*.py')}
                | {p.parent.name for p in (REPO_ROOT / 'test').glob('*/__init__.py')})
# Python modules whose rosdep key is not the module's name (ROS packages: module = package).
ROSDEP_KEYS = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'yaml': 'python3-yaml',
               'matplotlib': 'python3-matplotlib', 'sympy': 'python3-sympy',
               'rosbags': 'python3-rosbags-pip', 'pytest': 'python3-pytest',
               'dask': 'python3-dask-distributed-pip', 'numba': 'python3-numba',
               'setuptools': 'python3-setuptools'}
LAUNCH_FILES = sorted((REPO_ROOT / 'launch').glob('*.launch.xml'))


def package_dependencies():
    """Return ``{tag: set of keys}`` of package.xml's dependency tags."""
    root = ElementTree.parse(REPO_ROOT / 'package.xml').getroot()
    tags = ('depend', 'exec_depend', 'build_depend', 'test_depend')
    return {tag: {element.text.strip() for element in root.findall(tag)} for tag in tags}


def setup_arguments(monkeypatch):
    """Return the keyword arguments that setup.py passes to ``setuptools.setup``."""
    import setuptools

    captured = {}
    monkeypatch.setattr(setuptools, 'setup', lambda **kwargs: captured.update(kwargs))
    monkeypatch.chdir(REPO_ROOT)
    runpy.run_path(str(REPO_ROOT / 'setup.py'))
    return captured


def console_scripts(arguments):
    """Return ``{name: 'module:function'}`` of the console scripts."""
    return dict(re.fullmatch(r'\s*(\S+)\s*=\s*(\S+)\s*', entry).groups()
                for entry in arguments['entry_points']['console_scripts'])


def installed_files(arguments):
    """Return ``{installed path: source path}`` of setup.py's data_files."""
    return {str(Path(destination) / Path(source).name): source
            for destination, sources in arguments['data_files'] for source in sources}


def imported_modules(folder):
    """Return ``{top-level module: first file importing it}`` of every import under a folder."""
    found = {}
    for path in sorted((REPO_ROOT / folder).rglob('*.py')):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module]
            else:
                continue
            for name in names:
                found.setdefault(name.split('.')[0], str(path.relative_to(REPO_ROOT)))
    return found


@pytest.mark.parametrize('folder, tags', [('ofc_robot', ('depend', 'exec_depend')),
                                          ('ofc_nodes', ('depend', 'exec_depend')),
                                          ('test', ('depend', 'exec_depend', 'test_depend'))])
def test_every_import_is_a_declared_dependency(folder, tags):
    declared = set().union(*(package_dependencies()[tag] for tag in tags))
    missing = {}
    for module, where in imported_modules(folder).items():
        if module in sys.stdlib_module_names or module in OWN_PACKAGES:
            continue
        key = ROSDEP_KEYS.get(module, module)
        if key not in declared:
            missing[key] = where
    assert not missing, f'imported but not in package.xml <{"/".join(tags)}>: {missing}'


def test_pytest_timeout_is_a_test_dependency():
    uses_timeout = any('pytest.mark.timeout' in path.read_text()
                       for path in (REPO_ROOT / 'test').glob('*.py')) or \
        re.search(r'^timeout\s*=', (REPO_ROOT / 'pytest.ini').read_text(), re.MULTILINE)
    assert uses_timeout
    assert 'python3-pytest-timeout' in package_dependencies()['test_depend']


def test_pytest_xdist_is_a_test_dependency():
    # make test passes TEST_JOBS to pytest-xdist (0, one test after another, unless set).
    assert re.search(r'pytest .* -n \$\(TEST_JOBS\)', (REPO_ROOT / 'Makefile').read_text())
    assert 'python3-pytest-xdist' in package_dependencies()['test_depend']


def test_the_launch_files_dependencies_are_declared():
    assert LAUNCH_FILES, 'no launch/*.launch.xml'
    assert {'launch', 'launch_ros', 'launch_xml'} <= package_dependencies()['exec_depend']


def test_license_is_apache_2_in_full_and_as_spdx_everywhere(monkeypatch):
    text = (REPO_ROOT / 'LICENSE').read_text()
    assert 'Apache License' in text and 'Version 2.0, January 2004' in text
    for section in ('1. Definitions.', '4. Redistribution.', '9. Accepting Warranty or '
                    'Additional Liability.', 'END OF TERMS AND CONDITIONS'):
        assert section in text, section
    root = ElementTree.parse(REPO_ROOT / 'package.xml').getroot()
    assert [element.text for element in root.findall('license')] == ['Apache-2.0']
    assert setup_arguments(monkeypatch)['license'] == 'Apache-2.0'


class LaunchFile:
    """The nodes of one XML launch file, with its substitutions resolved to the install."""

    SUBSTITUTION = re.compile(r'\$\(([a-z-]+) ([^)]*)\)')

    # What the user gives for an argument without a default (params_file of a real robot).
    GIVEN = {'params_file': f'$(find-pkg-share {PACKAGE})/config/paper_1.yaml'}

    def __init__(self, path):
        self.path = path
        self.root = ElementTree.parse(path).getroot()
        assert self.root.tag == 'launch', path
        self.args = {a.get('name'): a.get('default') for a in self.root.iter('arg')}
        self.required = [name for name, default in self.args.items() if default is None]
        self.args.update({name: self.GIVEN[name] for name in self.required})

    def resolve(self, text):
        """Resolve ``$(var NAME)`` to the default and ``$(find-pkg-share ofc)`` to the share."""
        def substitute(match):
            kind, value = match.groups()
            if kind == 'var':
                assert value in self.args, f'{self.path.name}: no arg {value!r}'
                return self.resolve(self.args[value])
            assert (kind, value) == ('find-pkg-share', PACKAGE), \
                f'{self.path.name}: substitution {match.group(0)} not understood by the test'
            return f'share/{PACKAGE}'
        return self.SUBSTITUTION.sub(substitute, text)

    def nodes(self):
        """Return ``(executable, param files, {param: value}, {from: to})`` per node."""
        result = []
        for node in self.root.iter('node'):
            assert node.get('pkg') == PACKAGE, ElementTree.tostring(node)
            files = [self.resolve(p.get('from')) for p in node.findall('param')
                     if p.get('from') is not None]
            values = {p.get('name'): self.resolve(p.get('value')) for p in node.findall('param')
                      if p.get('from') is None}
            remaps = {r.get('from'): self.resolve(r.get('to')) for r in node.findall('remap')}
            result.append((node.get('exec'), files, values, remaps))
        return result


def node_classes(entry_point):
    """Return the Node subclasses that a console script runs: its module's, or its NODE_CLASSES."""
    from rclpy.node import Node

    module = importlib.import_module(entry_point.split(':')[0])
    if hasattr(module, 'NODE_CLASSES'):
        return list(module.NODE_CLASSES)
    classes = [c for _, c in inspect.getmembers(module, inspect.isclass)
               if issubclass(c, Node) and c.__module__ == module.__name__]
    assert len(classes) == 1, (entry_point, classes)
    return classes


def node_topics(cls, params_file, values):
    """Build a node as the launch file would and return the names of its topics."""
    import rclpy

    args = ['--ros-args', '--params-file', str(params_file)]
    for name, value in values.items():
        args += ['-p', f'{name}:={value}']
    context = rclpy.Context()
    rclpy.init(args=args, context=context)
    try:
        node = cls(args=args, context=context)
        try:
            return {e.topic_name for e in list(node.publishers) + list(node.subscriptions)}
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_there_is_a_launch_file_for_an_outside_robot_and_one_for_the_simulated_loop():
    started = {path.name: sorted(node[0] for node in LaunchFile(path).nodes())
               for path in LAUNCH_FILES}
    assert started['robot.launch.xml'] == ['controller', 'observer', 'reference']
    assert started['simulation.launch.xml'] == ['controller', 'observer', 'plant_simulator',
                                                'reference']
    # robot.launch.xml's three nodes in one process (ofc-robot): no name, which would rename
    # all three.
    assert started['robot_composed.launch.xml'] == ['ofc-robot']
    composed = LaunchFile(REPO_ROOT / 'launch' / 'robot_composed.launch.xml')
    assert all(node.get('name') is None for node in composed.root.iter('node'))
    # A real robot's launch needs its own parameter file: none drives paper-1 by default.
    # The composed one takes the same arguments as the three processes.
    robot = LaunchFile(REPO_ROOT / 'launch' / 'robot.launch.xml')
    assert robot.required == composed.required == ['params_file']
    assert set(robot.args) == set(composed.args)
    assert LaunchFile(REPO_ROOT / 'launch' / 'simulation.launch.xml').required == []
    for path in LAUNCH_FILES:
        for _, _, values, _ in LaunchFile(path).nodes():
            # Said explicitly, whatever the default: these files run on the wall clock.
            assert values['clock_mode'] == 'realtime' and values['use_sim_time'] == 'false'


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=[p.name for p in LAUNCH_FILES])
def test_a_launch_file_names_only_what_exists(path, monkeypatch, ros_domain):
    arguments = setup_arguments(monkeypatch)
    scripts = console_scripts(arguments)
    installed = installed_files(arguments)
    assert f'share/{PACKAGE}/launch/{path.name}' in installed, 'launch file not installed'
    for executable, files, values, remaps in LaunchFile(path).nodes():
        assert executable in scripts, f'{executable} is not a console script of setup.py'
        assert files, f'{executable} gets no parameter file'
        for file in files:
            assert file in installed, f'{file} is not installed by setup.py'
            source = REPO_ROOT / installed[file]
            assert source.is_file() and source.parent.name == 'config', source
        # The node is built with every parameter: an unknown one stops it (ConfigurationError).
        # A composed executable's parameters and remappings reach each of its nodes.
        topics = set().union(*(node_topics(cls, REPO_ROOT / installed[files[0]], values)
                               for cls in node_classes(scripts[executable])))
        if executable == 'reference':
            # It reads the pose only with start_mode first_pose (or recovery): the remap is
            # for those.
            topics |= set().union(*(
                node_topics(cls, REPO_ROOT / installed[files[0]],
                            {**values, 'start_mode': 'first_pose'})
                for cls in node_classes(scripts[executable])))
        for source_topic in remaps:
            assert '/' + source_topic in topics, \
                f'{path.name}: {executable} has no topic {source_topic!r} to remap: {topics}'
