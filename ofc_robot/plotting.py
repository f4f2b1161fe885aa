"""Plots of a run: the x-y path (Figs. 2 and 3), the error norms (Fig. 4), the torques."""

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402, I100

PLOT_FILES = ('path.png', 'errors.png', 'errors_log.png', 'torques.png')


def plot_run(columns, out_dir, title):
    """
    Write the PNG plots of one run.

    Parameters
    ----------
    columns : dict of numpy.ndarray
        The trajectory, by column name (see ``TRAJECTORY_COLUMNS``).
    out_dir : pathlib.Path
        Output folder.
    title : str
        Title put on every figure.

    Returns
    -------
    list of pathlib.Path
        The files written.

    """
    t = columns['t']
    written = []

    figure, axes = plt.subplots(figsize=(6, 6))
    axes.plot(columns['x'], columns['y'], label='robot (x, y)')
    axes.plot(columns['x_d'], columns['y_d'], '--', label='reference (x_d, y_d)')
    axes.plot(columns['x'][0], columns['y'][0], 'o', label='start')
    axes.set_xlabel('x [m]')
    axes.set_ylabel('y [m]')
    axes.set_aspect('equal', adjustable='datalim')
    axes.grid(True)
    axes.legend()
    axes.set_title(f'{title}: path in the (x, y) plane')
    written.append(save_figure(figure, out_dir / PLOT_FILES[0]))

    for name, log_scale in ((PLOT_FILES[1], False), (PLOT_FILES[2], True)):
        figure, axes = plt.subplots(figsize=(8, 4.5))
        axes.plot(t, columns['err_norm'], label='sqrt(x_e^2 + y_e^2 + phi_e^2)')
        axes.plot(t, columns['obs_err_norm'], label='observer error ||(eta~, X~)||')
        if log_scale:
            axes.set_yscale('log')
        axes.set_xlabel('t [s]')
        axes.set_ylabel('error norm')
        axes.grid(True, which='both')
        axes.legend()
        axes.set_title(f'{title}: error norms (Fig. 4)')
        written.append(save_figure(figure, out_dir / name))

    figure, axes = plt.subplots(figsize=(8, 4.5))
    axes.plot(t, columns['tau_1'], label='tau_1 (right wheel)')
    axes.plot(t, columns['tau_2'], label='tau_2 (left wheel)')
    axes.set_xlabel('t [s]')
    axes.set_ylabel('torque [N m]')
    axes.grid(True)
    axes.legend()
    axes.set_title(f'{title}: wheel torques')
    written.append(save_figure(figure, out_dir / PLOT_FILES[3]))
    return written


def save_figure(figure, path):
    """Save ``figure`` to ``path`` (the plots' one resolution), close it, return ``path``."""
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
