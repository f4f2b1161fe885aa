"""Bounded soak: one minute in real time at 200 Hz, no growth in memory or CPU, no drift."""

import numpy as np
from ofc_nodes.tools.processes import allocate_domain_id
from ofc_robot.simulation import read_csv
from test_loop import finish, start_loop

DURATION = 60


def test_one_minute_at_200_hz_shows_no_growth_and_no_drift(tmp_path, request):
    domain_id = allocate_domain_id(request.node.nodeid)
    process, out = start_loop(tmp_path, 'soak', domain_id, '--scenario', 'circle', '--clock',
                              'realtime', '--rate', '200', '--duration', str(DURATION),
                              '--quiet', wall_limit=DURATION + 120)
    summary = finish(process, out, DURATION + 120)
    assert summary['status'] == 'complete'
    assert summary['non_finite_published'] == {}
    resources = summary['resources']
    for node in ('plant_simulator', 'observer', 'controller', 'reference'):
        samples = np.array(resources[node])  # wall [s], resident [kB], CPU [s]
        settled = samples[samples[:, 0] > 15.0]
        assert len(settled) >= 6, node
        growth_kb = settled[-1, 1] - settled[0, 1]
        assert growth_kb < 4096, f'{node} grew by {growth_kb} kB'
        # CPU use per wall second in the first and second halves of the settled part.
        half = len(settled) // 2
        first = np.diff(settled[:half + 1, 2]).sum() / np.diff(settled[:half + 1, 0]).sum()
        second = np.diff(settled[half:, 2]).sum() / np.diff(settled[half:, 0]).sum()
        assert second < 1.5 * first + 0.05, f'{node} CPU {first:.2f} -> {second:.2f}'
    columns = read_csv(out / 'trajectory.csv')
    late = columns['err_norm'][columns['t'] > DURATION - 20]
    middle = columns['err_norm'][(columns['t'] > 30) & (columns['t'] < 40)]
    assert late.max() < 0.05
    assert late.mean() <= middle.mean() + 0.005  # converged and stays there: no drift
