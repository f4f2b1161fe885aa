#!/usr/bin/env python3
"""
Compute the numbers of docs/results.md for planned goals and paths (issue #17) as Markdown.

Every closed-loop run is ``ofc-sim --mode sampled``'s loop (``simulate_sampled``: 100 Hz, the
midpoint scheme, the nominal plant), one at a time:

* goals from 8 start poses to the origin (0.5-5 m, behind, beside, any heading): the plan's
  duration, ``err_norm`` and the yaw error at the plan's end + 5 s, the peak torque;
* paper-1's push at 30 s: ``err_norm`` at 60 s with ``recovery.enabled`` true and false;
* a grid planner's jagged path (5 cm cells, a staircase, two 90-degree corners): the
  cross-track error of the plan and of the robot, and ``err_norm`` on the last pose;
* a new goal mid-motion: the largest jumps of ``v_d``, ``v_d_dot`` and ``w_d`` at the switch,
  and the torque's largest change in one period at the switch against the run's largest;
* how long a request takes to plan (wall clock);
* arrival under +-20 % plant mismatch, planned goals against the paper's regulation
  (``simulate_batch``, the scenarios' midpoint scheme).

Run from the repository root::

    timeout 1800 .venv/bin/python bench/goals_bench.py
"""

import argparse
from dataclasses import replace
import math
import time

import numpy as np
from ofc_robot.batch import BatchRun, simulate_batch
from ofc_robot.controller import ControllerGains
from ofc_robot.model import RobotModel, RobotParameters
from ofc_robot.planning import cross_track, PlannedReference, PlanningLimits, RecoverySettings
from ofc_robot.scenario import load_scenario, Scenario
from ofc_robot.simulation import simulate_sampled

try:
    from machine_info import machine
except ImportError:  # run as a module
    from bench.machine_info import machine

GOAL = (0.0, 0.0, 0.0)
# (x, y, yaw) of the robot and the reference at t = 0; the goal is the origin facing +x.
STARTS = (
    ('goal ahead', (-2.0, 0.0, 0.0)),
    ('goal straight behind', (1.5, 0.0, 0.0)),
    ('goal purely beside (right)', (0.0, 1.0, 0.0)),
    ('goal purely beside (left), close', (0.0, -0.5, 0.0)),
    ('reversed heading', (3.0, 2.0, math.pi)),
    ('far, any heading', (-2.0, -3.0, 1.0)),
    ('across, turned 90 degrees', (1.0, 1.0, math.pi / 2)),
    ('far, behind-right', (4.0, -2.5, -2.5)),
)
SETTLE = 5.0  # arrival is judged this long after the plan ends [s]
SWITCHES = (1.0, 2.5, 4.0)  # times of a new goal mid-motion [s]


def goal_scenario(start, duration, goals, recovery=None):
    """Return a scenario: the robot and the reference at ``start``, goals ``[(t, pose)]``."""
    columns = {'time': [t for t, _ in goals], 'x': [p[0] for _, p in goals],
               'y': [p[1] for _, p in goals], 'yaw': [p[2] for _, p in goals]}
    return Scenario(name='goal', initial_pose=start, reference_pose=start, duration=duration,
                    profile={'type': 'goals', 'goals': columns},
                    recovery=recovery or RecoverySettings())


def peak_torque(columns):
    """Return the largest |torque| of a run [N m]."""
    return float(np.abs(np.column_stack([columns['tau_1'], columns['tau_2']])).max())


def goals_table(limit):
    """Return the rows of the 8-start-pose table."""
    rows = []
    for label, start in STARTS:
        probe = goal_scenario(start, 1.0, [(0.0, GOAL)])
        outcome = probe.make_reference().timeline.goal(0.0, GOAL)
        duration = outcome.duration + SETTLE
        began = time.perf_counter()
        result = simulate_sampled(goal_scenario(start, duration, [(0.0, GOAL)]))
        wall = time.perf_counter() - began
        c = result.columns
        yaw = abs(math.remainder(c['phi'][-1] - GOAL[2], 2.0 * math.pi))
        distance = math.hypot(start[0] - GOAL[0], start[1] - GOAL[1])
        rows.append((label, start, distance, outcome.duration, float(c['err_norm'][-1]), yaw,
                     peak_torque(c), wall))
    print('### Goals from 8 start poses (closed loop, 100 Hz, midpoint, nominal plant)\n')
    print('| start | (x, y, yaw) | distance [m] | plan [s] | err_norm at plan + 5 s | '
          '\\|yaw error\\| [rad] | peak \\|tau\\| [N m] |')
    print('|---|---|---|---|---|---|---|')
    for label, start, distance, plan, err, yaw, tau, _ in rows:
        pose = ', '.join(f'{v:.3g}' for v in start)
        print(f'| {label} | ({pose}) | {distance:.2f} | {plan:.2f} | {err:.2e} | {yaw:.2e} | '
              f'{tau:.1f} |')
    worst = max(r[4] for r in rows)
    print(f'\nLargest err_norm {worst:.2e} (< 0.01: {worst < 0.01}); largest yaw error '
          f'{max(r[5] for r in rows):.2e} rad; largest torque {max(r[6] for r in rows):.1f} '
          f'N m against planning.torque_limit {limit:g} N m; wall time per run '
          f'{np.median([r[7] for r in rows]):.1f} s '
          '(median).\n')


def push_table():
    """Print paper-1's push recovered or left to regulation."""
    base = load_scenario('paper-1')
    print('### paper-1: the 1.5 m push at 30 s, recovery at rest against regulation\n')
    print('Error to the parked pose (the reference at 29.99 s): sqrt(dx^2 + dy^2 + dyaw^2); '
          'with recovery the reference leaves the goal for the measured pose and plans back, '
          'so err_norm (to the reference) and the error to the goal differ until it is back.\n')
    print('| recovery | error to the goal at 35 s | at 45 s | at 60 s | err_norm at 60 s | '
          'peak \\|tau\\| after 30 s [N m] |')
    print('|---|---|---|---|---|---|')
    for enabled in (True, False):
        scenario = base.with_changes(recovery=RecoverySettings(enabled=enabled))
        c = simulate_sampled(scenario).columns
        t = c['t']
        parked = int(np.searchsorted(t, 29.99))
        goal = (c['x_d'][parked], c['y_d'][parked], c['phi_d'][parked])
        yaw = np.remainder(c['phi'] - goal[2] + math.pi, 2.0 * math.pi) - math.pi
        error = np.sqrt((c['x'] - goal[0]) ** 2 + (c['y'] - goal[1]) ** 2 + yaw ** 2)
        at = [float(np.interp(when, t, error)) for when in (35.0, 45.0, 60.0)]
        after = t >= 30.0
        tau = float(np.abs(np.column_stack([c['tau_1'], c['tau_2']])[after]).max())
        print(f'| {"on" if enabled else "off (the paper)"} | {at[0]:.3g} | {at[1]:.2e} | '
              f'{at[2]:.2e} | {float(np.interp(60.0, t, c["err_norm"])):.2e} | {tau:.1f} |')
    print()


def path_table():
    """Return the jagged grid path's cross-track errors, planned and driven."""
    scenario = load_scenario('path')
    reference = scenario.make_reference()
    reference.sample(scenario.duration)
    (when, _, outcome), = reference.outcomes
    path = scenario.profile['path']
    polyline = np.column_stack([path['x'], path['y']])
    end = when + outcome.duration
    times = np.arange(0.0, end, 0.01)
    planned = np.array([reference.pose(t)[:2] for t in times])
    c = simulate_sampled(scenario).columns
    driven = np.column_stack([c['x'], c['y']])
    last = (path['x'][-1], path['y'][-1])
    print("### A grid planner's jagged path (config/path.yaml: 5 cm cells, a staircase, two "
          '90-degree corners)\n')
    print('| plan [s] | cross-track, plan [m] | cross-track, robot [m] | err_norm at the end | '
          'distance to the last point [m] | peak \\|tau\\| [N m] |')
    print('|---|---|---|---|---|---|')
    print(f'| {outcome.duration:.2f} | {cross_track(polyline, planned).max():.4f} | '
          f'{cross_track(polyline, driven).max():.4f} | {c["err_norm"][-1]:.2e} | '
          f'{math.hypot(c["x"][-1] - last[0], c["y"][-1] - last[1]):.2e} | '
          f'{peak_torque(c):.1f} |\n')


def switch_table():
    """Return the continuity of a new goal mid-motion, planned and in the closed loop."""
    model, gains = RobotModel(RobotParameters()), ControllerGains()
    first, second = (3.0, 1.0, 0.5), (-1.0, 2.0, 2.0)
    print('### A new goal mid-motion: jumps at the switch\n')
    print('| switch [s] | \\|jump v_d\\| | \\|jump v_d_dot\\| | \\|jump w_d\\| | '
          '\\|jump v_d_ddot\\| | \\|jump w_d_dot\\| | torque change in the period of the '
          'switch [N m] | largest elsewhere [N m] |')
    print('|---|---|---|---|---|---|---|---|')
    for switch in SWITCHES:
        reference = PlannedReference((0.0, 0.0, 0.0), PlanningLimits(), gains, model)
        reference.goal(0.0, first)
        before = reference.sample(switch)
        outcome = reference.goal(switch, second)
        after = reference.sample(switch)
        jumps = [abs(getattr(after, n) - getattr(before, n))
                 for n in ('v_d', 'v_d_dot', 'w_d', 'v_d_ddot', 'w_d_dot')]
        scenario = goal_scenario((0.0, 0.0, 0.0), switch + outcome.duration + 2.0,
                                 [(0.0, first), (switch, second)])
        c = simulate_sampled(scenario).columns
        tau = np.column_stack([c['tau_1'], c['tau_2']])
        steps = np.abs(np.diff(tau, axis=0)).max(axis=1)
        index = int(np.searchsorted(c['t'], switch))
        window = slice(max(index - 2, 0), index + 2)
        near = float(steps[window].max())
        steps[window] = 0.0
        print(f'| {switch:g} | {jumps[0]:.1e} | {jumps[1]:.1e} | {jumps[2]:.1e} | '
              f'{jumps[3]:.1e} | {jumps[4]:.1e} | {near:.3f} | {steps.max():.3f} |')
    print()


def timing_table():
    """Print how long a request takes to plan (median of the 8 goals, from rest and moving)."""
    model, gains = RobotModel(RobotParameters()), ControllerGains()
    rest, moving = [], []
    for _, start in STARTS:
        reference = PlannedReference(start, PlanningLimits(), gains, model)
        began = time.perf_counter()
        reference.goal(0.0, GOAL)
        rest.append(time.perf_counter() - began)
        began = time.perf_counter()
        reference.goal(2.0, (start[0], start[1] + 1.0, start[2]))
        moving.append(time.perf_counter() - began)
    print('### Time to plan a request (wall clock, this process)\n')
    print('| request | median [s] | largest [s] |')
    print('|---|---|---|')
    print(f'| goal from rest (the 8 goals above) | {np.median(rest):.3f} | {max(rest):.3f} |')
    print(f'| new goal 2 s into each of those plans | {np.median(moving):.3f} | '
          f'{max(moving):.3f} |\n')


def mismatch_table(draws, seed=2004):
    """
    Print the arrival rate under +-20 % plant mismatch: planned goals against regulation.

    For each start pose, ``draws`` plants with ``m_c, I_c, d11, d22, a, r, b`` each uniform
    within +-20 % of the nominal values that the observer and the controller keep (as
    config/studies/paper_1_mismatch.yaml), through ``simulate_batch`` (the scenarios'
    scheme, the default midpoint). Planned: the goal sent at t = 0 from the start. Regulated:
    the paper's parking profile, the reference resting on the goal from t = 0. Success:
    ``err_norm < 0.01`` at the plan's duration + 5 s, for both.
    """
    generator = np.random.default_rng(seed)
    nominal = RobotParameters()
    names = ('m_c', 'I_c', 'd11', 'd22', 'a', 'r', 'b')
    planned, regulated, rows = 0, 0, []
    for label, start in STARTS:
        duration = goal_scenario(start, 1.0, [(0.0, GOAL)]).make_reference().timeline.goal(
            0.0, GOAL).duration + SETTLE
        plants = [replace(nominal, **{name: getattr(nominal, name) * factor for name, factor
                                      in zip(names, generator.uniform(0.8, 1.2, len(names)))})
                  for _ in range(draws)]
        plan = goal_scenario(start, duration, [(0.0, GOAL)])
        park = Scenario(name='park', initial_pose=start, reference_pose=GOAL, duration=duration,
                        profile={'type': 'parking'})
        counts, medians = [], []
        for scenario in (plan, park):
            batch = simulate_batch([BatchRun(scenario, plant_robot=plant) for plant in plants],
                                   record=('err_norm',))
            final = np.array([batch.run(index).columns['err_norm'][-1]
                              for index in range(draws)])
            counts.append(int(np.sum(final < 0.01)))
            medians.append(float(np.median(final)))
        planned, regulated = planned + counts[0], regulated + counts[1]
        rows.append((label, duration, *counts, *medians))
    print(f'### Arrival under +-20 % plant mismatch ({draws} plants per start, midpoint scheme)\n')
    print('| start | judged at [s] | planned: err_norm < 0.01 | median err_norm | '
          'regulation: err_norm < 0.01 | median err_norm |')
    print('|---|---|---|---|---|---|')
    for label, duration, plan_count, park_count, plan_median, park_median in rows:
        print(f'| {label} | {duration:.1f} | {plan_count}/{draws} | {plan_median:.3g} | '
              f'{park_count}/{draws} | {park_median:.3g} |')
    total = draws * len(STARTS)
    print(f'| all | | {planned}/{total} ({100.0 * planned / total:.0f} %) | | '
          f'{regulated}/{total} ({100.0 * regulated / total:.0f} %) | |\n')


def main(argv=None):
    """Print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--draws', type=int, default=25,
                        help='mismatched plants per start pose (default 25)')
    args = parser.parse_args(argv)
    print('Machine:\n')
    for line in machine():
        print(f'- {line}')
    print()
    goals_table(PlanningLimits().torque_limit)
    push_table()
    path_table()
    switch_table()
    timing_table()
    mismatch_table(args.draws)


if __name__ == '__main__':
    main()
