"""Checks of the PNG plots of a run: size, not blank, the lines drawn, the data they show."""

import matplotlib.colors
import matplotlib.image
import numpy as np
from ofc_robot import plotting

# Figure size [in] of each plot, and the resolution they are saved at (ofc_robot/plotting.py).
SIZES = {'path.png': (6, 6), 'errors.png': (8, 4.5), 'errors_log.png': (8, 4.5),
         'torques.png': (8, 4.5)}
DPI = 110
# The columns drawn as the first two lines of each plot (x, y), in matplotlib's colours C0, C1.
LINES = {'path.png': (('x', 'y'), ('x_d', 'y_d')),
         'errors.png': (('t', 'err_norm'), ('t', 'obs_err_norm')),
         'errors_log.png': (('t', 'err_norm'), ('t', 'obs_err_norm')),
         'torques.png': (('t', 'tau_1'), ('t', 'tau_2'))}


def line_pixels(image, colour):
    """Return the (row, column) indices of the pixels drawn in a colour."""
    rgb = np.asarray(matplotlib.colors.to_rgb(colour))
    return np.nonzero(np.abs(image[..., :3] - rgb).max(axis=-1) < 0.08)


def check_drawn(path):
    """Check that a written plot is an image with something drawn on it; return the image."""
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and min(image.shape[:2]) > 100, (path, image.shape)
    assert image[..., :3].std() > 0.05, f'{path} is blank'
    return image


def check_png(path):
    """
    Check one written plot: its size, that it is not blank, and that both lines are drawn.

    Each time series (and the path) spans the plot: its first line covers a large part of
    the figure's width, which an empty or collapsed axis would not.
    """
    image = check_drawn(path)
    width, height = SIZES[path.name]
    assert image.shape[:2] == (round(height * DPI), round(width * DPI)), (path, image.shape)
    # The second line of the path plot is the reference's path, a point for a reference that
    # turns on the spot (paper-2); in the others it is a time series.
    for colour in ('C0',) if path.name == 'path.png' else ('C0', 'C1'):
        rows, columns = line_pixels(image, colour)
        assert rows.size > 200, f'{path}: no line in {colour}'
    _, columns = line_pixels(image, 'C0')
    assert np.ptp(columns) > 0.3 * image.shape[1], f'{path}: the first line spans too little'


def capture_figures(monkeypatch):
    """
    Record, for every plot saved from now on, each line's data and the axes' limits.

    Returns
    -------
    dict
        ``{file name: (list of (x, y) arrays per line, x limits, y limits)}``, filled in as
        the plots are written.

    """
    captured = {}
    save = plotting.save_figure

    def recording_save(figure, path):
        axes = figure.axes[0]
        lines = [(np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float))
                 for line in axes.get_lines()]
        captured[path.name] = (lines, axes.get_xlim(), axes.get_ylim())
        return save(figure, path)

    monkeypatch.setattr(plotting, 'save_figure', recording_save)
    return captured


def check_plotted_data(captured, columns):
    """Check that each plot draws the run's columns and that its axes show their whole range."""
    assert set(captured) == set(LINES)
    for name, expected in LINES.items():
        lines, x_limits, y_limits = captured[name]
        for (x, y), (x_name, y_name) in zip(lines, expected):
            np.testing.assert_array_equal(x, columns[x_name], err_msg=name)
            np.testing.assert_array_equal(y, columns[y_name], err_msg=name)
            finite = np.isfinite(y) & (y > 0 if name == 'errors_log.png' else True)
            assert x_limits[0] <= x.min() and x.max() <= x_limits[1], (name, x_limits)
            assert y_limits[0] <= y[finite].min() and y[finite].max() <= y_limits[1], \
                (name, y_limits)
