"""
Runs again of a real-time loop test whose run the machine starved.

On a loaded machine a node may be descheduled for a large part of a second. A run where that
happened (each test says how it tells, from stamps or logged events) is not the run its
assertions are about, so it goes again, a bounded number of times, and each run's report is
kept for the failure message.
"""

from ofc_nodes.tools.processes import allocate_domain_id
import pytest


def first_unstarved_run(tmp_path, request, attempts, run, starved_why):
    """
    Return the result of the first run that was not starved, and every run's report.

    Parameters
    ----------
    tmp_path : pathlib.Path
        The test's folder: attempt ``N`` runs in its subfolder ``N``.
    request : pytest.FixtureRequest
        The test's, whose id with the attempt's number seeds each run's own domain id.
    attempts : int
        How many runs at most.
    run : callable
        ``run(folder, domain_id)`` -> ``(result, starved, report)``: one run, whether the
        machine starved it, and one line on it.
    starved_why : str
        What the failure says when every run was starved.

    Returns
    -------
    tuple
        ``(result, reports)``: the unstarved run's result and the reports, ``attempt N: ...``.

    """
    reports = []
    for attempt in range(attempts):
        folder = tmp_path / str(attempt)
        folder.mkdir()
        result, starved, report = run(
            folder, allocate_domain_id(f'{request.node.nodeid}-{attempt}'))
        reports.append(f'attempt {attempt}: {report}')
        if not starved:
            return result, reports
    pytest.fail(f'{starved_why}:\n' + '\n'.join(reports))
