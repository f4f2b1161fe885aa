"""
Tests of the controller (22)-(30) against the closed-loop equations (20), (29), (31), (33).

Each correction of a printed equation has a test that fails on the printed version.
"""

import math

from closed_loop import ClosedLoop, omega_terms, random_state, rich_profile
import numpy as np
from ofc_robot import controller as law
from ofc_robot.controller import ControllerGains, ReferenceSample
from ofc_robot.model import RobotModel
from ofc_robot.observer import PassiveObserver
from ofc_robot.transform import q_entries
import pytest

MODEL = RobotModel()
GAINS = ControllerGains()
OBSERVER = PassiveObserver(MODEL)
SEEDS = range(6)


def make_loop():
    return ClosedLoop(MODEL, OBSERVER, GAINS, rich_profile())


def closed_loop_29_31(loop, t, z):
    """Right-hand sides of (29) (with phibar_e in (28)) and (31), from the true state."""
    s = loop.signals(t, z)
    out = s['output']
    x_e, y_e, phi_bar = s['x_e'], s['y_e'], s['phibar_e']
    v_t, w_t, w_hat = s['v_tilde'], s['w_tilde'], s['w_hat']
    ref = loop.reference(t, z)
    k = out.k
    w1 = math.sqrt(1 + x_e ** 2 + y_e ** 2)
    w2 = math.sqrt(1 + x_e ** 2 + (1 - k ** 2) * y_e ** 2)
    g = GAINS
    dx = -g.c1 * x_e / w1 + y_e * (w_hat + w_t) + out.vbar + v_t
    dy = (-k * ref.v_d * y_e / w1 - x_e * (w_hat + w_t)
          + ref.v_d / w1 * (math.sin(phi_bar) * w2 - (math.cos(phi_bar) - 1) * k * y_e))
    dphibar = (-g.c2 * phi_bar / math.sqrt(1 + phi_bar ** 2)
               + (1 - k * x_e / w2) * (out.wbar + w_t)
               - k * x_e * y_e * (out.vbar + v_t) / (w2 * w1 ** 2))
    omega = omega_terms(loop, t, z)
    # The unknown parts of the error rates: d(x_e, y_e, phi_e) - known = (y_e w~ + v~, -x_e w~,
    # w~); alpha's derivative along them is what (31) subtracts.
    unknown = (y_e * w_t + v_t, -x_e * w_t, w_t)
    _, d_alpha_v = law.alpha_v_and_rate(x_e, y_e, s['phi_e'], ref.v_d, *unknown, 0.0, g)
    _, d_alpha_w, *_ = law.alpha_w_and_rate(t, x_e, y_e, s['phi_e'], ref.v_d, ref.v_d_dot,
                                            ref.w_d, unknown + (0.0, 0.0, 0.0, 0.0), g)
    speed = s['v_hat'] ** 2 + w_hat ** 2
    dvbar = (-g.c3 * out.vbar - d_alpha_v + omega[0] - g.delta_v * speed * out.vbar
             + k * x_e * y_e * phi_bar / (w2 * w1 ** 2))
    dwbar = (-g.c4 * out.wbar - d_alpha_w + omega[1] - (1 - k * x_e / w2) * phi_bar
             - g.delta_w * speed * out.wbar)
    return {'x_e': dx, 'y_e': dy, 'phibar_e': dphibar, 'vbar': dvbar, 'wbar': dwbar}


@pytest.mark.parametrize('seed', SEEDS)
def test_closed_loop_obeys_29_and_31(seed):
    rng = np.random.default_rng(seed)
    loop = make_loop()
    t = float(rng.uniform(0, 40))
    z = random_state(rng)
    expected = closed_loop_29_31(loop, t, z)
    for name, value in expected.items():
        assert loop.rate(name, t, z) == pytest.approx(value, rel=1e-7, abs=1e-8), name


@pytest.mark.parametrize('seed', SEEDS)
def test_estimated_velocities_obey_20(seed):
    rng = np.random.default_rng(100 + seed)
    loop = make_loop()
    t = float(rng.uniform(0, 40))
    z = random_state(rng)
    out = loop.signals(t, z)['output']
    omega = omega_terms(loop, t, z)
    assert loop.rate('v_hat', t, z) == pytest.approx(out.tau_vc + omega[0], rel=1e-7, abs=1e-8)
    assert loop.rate('w_hat', t, z) == pytest.approx(out.tau_wc + omega[1], rel=1e-7, abs=1e-8)


def printed_torque(v_hat, w_hat, tau_vc, tau_wc, model):
    """(22) as printed: signs of the first two terms flipped and tau_vc twice."""
    b_matrix = model.B
    nu_hat = np.array([v_hat, w_hat])
    inner = (np.linalg.inv(b_matrix) @ model.N_c @ b_matrix @ nu_hat * w_hat
             - np.linalg.inv(b_matrix) @ model.M_inv @ model.D @ b_matrix @ nu_hat
             + np.array([tau_vc, tau_vc]))
    return tuple(model.M @ b_matrix @ inner)


def test_corrected_22_equals_the_matrix_form():
    rng = np.random.default_rng(3)
    for _ in range(10):
        v, w, a, b = rng.normal(size=4)
        nu = np.array([v, w])
        bm = MODEL.B
        expected = MODEL.M @ bm @ (np.array([a, b]) - np.linalg.inv(bm) @ MODEL.N_c @ bm @ nu * w
                                   + np.linalg.inv(bm) @ MODEL.M_inv @ MODEL.D @ bm @ nu)
        np.testing.assert_allclose(law.torque_from_inputs(v, w, a, b, MODEL), expected,
                                   atol=1e-12)


def test_printed_22_breaks_20(monkeypatch):
    rng = np.random.default_rng(4)
    loop = make_loop()
    t = 3.0
    z = random_state(rng)
    monkeypatch.setattr(law, 'torque_from_inputs', printed_torque)
    out = loop.signals(t, z)['output']
    omega = omega_terms(loop, t, z)
    error = abs(loop.rate('w_hat', t, z) - out.tau_wc - omega[1])
    assert error > 1e-2


def test_printed_30_without_the_time_derivative_breaks_31(monkeypatch):
    rng = np.random.default_rng(5)
    loop = make_loop()
    t = 2.0  # sin(lambda3 t) != 0, so d alpha_w / dt matters
    z = random_state(rng)
    original = law.alpha_w_and_rate

    def without_time(t, x_e, y_e, phi_e, v_d, v_d_dot, w_d, direction, gains, xp=math):
        return original(t, x_e, y_e, phi_e, v_d, v_d_dot, w_d, tuple(direction[:6]) + (0.0,),
                        gains, xp)

    expected_right = closed_loop_29_31(loop, t, z)['wbar']
    assert loop.rate('wbar', t, z) == pytest.approx(expected_right, rel=1e-7, abs=1e-8)
    monkeypatch.setattr(law, 'alpha_w_and_rate', without_time)
    expected = closed_loop_29_31(loop, t, z)['wbar']
    assert abs(loop.rate('wbar', t, z) - expected) > 1e-3


def printed_alpha_w_and_rate(t, x_e, y_e, phi_e, v_d, v_d_dot, w_d, direction, gains, xp=math):
    """(28) as printed, dividing by sqrt(1 + phi_e^2); its rate by central differences."""
    def alpha(t, x_e, y_e, phi_e, v_d, v_d_dot, w_d):
        g = gains
        k = g.lambda1 * v_d + g.lambda2 * math.cos(g.lambda3 * t)
        k_dot = g.lambda1 * v_d_dot - g.lambda2 * g.lambda3 * math.sin(g.lambda3 * t)
        w1 = math.sqrt(1 + x_e ** 2 + y_e ** 2)
        w2 = math.sqrt(1 + x_e ** 2 + (1 - k ** 2) * y_e ** 2)
        phibar = phi_e + math.asin(k * y_e / w1)
        f = (k_dot * y_e + k * g.c1 * x_e ** 2 * y_e / w1 ** 3
             + k * v_d * (1 + x_e ** 2) * math.sin(phi_e) / w1 ** 2)
        value = (-g.c2 * phibar / math.sqrt(1 + phi_e ** 2) + w_d - f / w2) / (1 - k * x_e / w2)
        return value, k, w1, w2, phibar

    point = np.array([x_e, y_e, phi_e, v_d, v_d_dot, w_d, t])
    step = np.array(direction, dtype=float)
    h = 1e-4

    def along(s):
        p = point + s * step
        return alpha(p[6], *p[:6])[0]

    rate = (-along(2 * h) + 8 * along(h) - 8 * along(-h) + along(-2 * h)) / (12 * h)
    value, k, w1, w2, phibar = alpha(t, x_e, y_e, phi_e, v_d, v_d_dot, w_d)
    return value, rate, k, w1, w2, phibar


def v1_rate_and_bound(loop, t, z):
    """dV1/dt along the loop, the first line of (33), and the nonlinear damping terms."""
    s = loop.signals(t, z)
    rate = sum(s[n] * loop.rate(n, t, z) for n in ('phibar_e', 'vbar', 'wbar'))
    bound = (-GAINS.c2 * s['phibar_e'] ** 2 / math.sqrt(1 + s['phibar_e'] ** 2)
             - GAINS.c3 * s['vbar'] ** 2 - GAINS.c4 * s['wbar'] ** 2)
    speed = s['v_hat'] ** 2 + s['w_hat'] ** 2
    damping = -speed * (GAINS.delta_v * s['vbar'] ** 2 + GAINS.delta_w * s['wbar'] ** 2)
    return rate, bound, damping


def exact_observer_state(rng):
    """Return a state whose observer error is zero and where |phi_e| > |phibar_e|."""
    z = random_state(rng)
    z[5:8] = z[0:3]
    q11, q12, q21, q22 = q_entries(z[2], MODEL)
    z[8:10] = (q11 * z[3] + q12 * z[4], q21 * z[3] + q22 * z[4])
    return z


@pytest.mark.parametrize('seed', SEEDS)
def test_lyapunov_33_holds_with_exact_estimates(seed):
    rng = np.random.default_rng(200 + seed)
    loop = make_loop()
    z = exact_observer_state(rng)
    rate, bound, damping = v1_rate_and_bound(loop, 1.0, z)
    # With no observer error, dV1/dt is the bound of (33) plus the nonlinear damping (<= 0).
    assert rate == pytest.approx(bound + damping, rel=1e-7, abs=1e-8)
    assert rate <= bound


def test_printed_28_breaks_33(monkeypatch):
    loop = make_loop()
    monkeypatch.setattr(law, 'alpha_w_and_rate', printed_alpha_w_and_rate)
    violations = 0
    rng = np.random.default_rng(300)
    for _ in range(10):
        z = exact_observer_state(rng)
        s = loop.signals(1.0, z)
        if abs(s['phi_e']) > abs(s['phibar_e']) + 0.2:
            rate, bound, _ = v1_rate_and_bound(loop, 1.0, z)
            violations += rate > bound + 1e-6
    assert violations > 0


def test_lyapunov_36_first_line_on_the_manifold():
    """On phibar_e = vbar = wbar = 0 with exact estimates, (36) holds with equality."""
    loop = make_loop()
    t = 4.0
    ref_pose = (0.5, -0.3, 0.4)
    x_e, y_e = 0.8, -0.6
    ref = loop.reference(t, np.concatenate([np.zeros(10), ref_pose]))
    phi_d = ref_pose[2]
    k = GAINS.lambda1 * ref.v_d + GAINS.lambda2 * math.cos(GAINS.lambda3 * t)
    phi_e = -math.asin(k * y_e / math.sqrt(1 + x_e ** 2 + y_e ** 2))
    phi = phi_d + phi_e
    # Position from (23) inverted.
    x = ref_pose[0] + math.cos(phi) * x_e - math.sin(phi) * y_e
    y = ref_pose[1] + math.sin(phi) * x_e + math.cos(phi) * y_e
    alpha_v, _ = law.alpha_v_and_rate(x_e, y_e, phi_e, ref.v_d, 0, 0, 0, 0, GAINS)
    alpha_w, *_ = law.alpha_w_and_rate(t, x_e, y_e, phi_e, ref.v_d, ref.v_d_dot, ref.w_d,
                                       (0,) * 7, GAINS)
    omega = MODEL.body_to_wheel(alpha_v, alpha_w)
    q11, q12, q21, q22 = q_entries(phi, MODEL)
    z = np.array([x, y, phi, *omega, x, y, phi, q11 * omega[0] + q12 * omega[1],
                  q21 * omega[0] + q22 * omega[1], *ref_pose])
    s = loop.signals(t, z)
    assert s['phibar_e'] == pytest.approx(0.0, abs=1e-12)
    assert s['vbar'] == pytest.approx(0.0, abs=1e-12)
    assert s['wbar'] == pytest.approx(0.0, abs=1e-12)
    w1_sq = 1 + x_e ** 2 + y_e ** 2
    v2_rate = (x_e * loop.rate('x_e', t, z) + y_e * loop.rate('y_e', t, z)) / math.sqrt(w1_sq)
    expected = -(GAINS.c1 * x_e ** 2 + k * ref.v_d * y_e ** 2) / w1_sq
    assert v2_rate == pytest.approx(expected, rel=1e-7)


def test_partials_match_sympy():
    """The forward-mode rate equals the sum of sympy's partial derivatives times the rates."""
    sympy = pytest.importorskip('sympy')
    x, y, p, vd, vdd, wd, t = sympy.symbols('x y p vd vdd wd t', real=True)
    g = GAINS
    k = g.lambda1 * vd + g.lambda2 * sympy.cos(g.lambda3 * t)
    k_dot = g.lambda1 * vdd - g.lambda2 * g.lambda3 * sympy.sin(g.lambda3 * t)
    w1 = sympy.sqrt(1 + x ** 2 + y ** 2)
    w2 = sympy.sqrt(1 + x ** 2 + (1 - k ** 2) * y ** 2)
    phibar = p + sympy.asin(k * y / w1)
    f = (k_dot * y + k * g.c1 * x ** 2 * y / w1 ** 3
         + k * vd * (1 + x ** 2) * sympy.sin(p) / w1 ** 2)
    alpha_w = (-g.c2 * phibar / sympy.sqrt(1 + phibar ** 2) + wd - f / w2) / (1 - k * x / w2)
    alpha_v = -g.c1 * x / w1 + vd * sympy.cos(p)
    variables = (x, y, p, vd, vdd, wd, t)
    rng = np.random.default_rng(11)
    for _ in range(5):
        point = dict(zip(variables, [*rng.uniform(-2, 2, 3), *rng.uniform(-0.5, 0.5, 3),
                                     rng.uniform(0, 30)]))
        direction = rng.normal(size=7)
        expected_w = sum(float(sympy.diff(alpha_w, v).subs(point)) * d
                         for v, d in zip(variables, direction))
        value_w, rate_w, *_ = law.alpha_w_and_rate(
            point[t], point[x], point[y], point[p], point[vd], point[vdd], point[wd],
            direction, g)
        assert value_w == pytest.approx(float(alpha_w.subs(point)), rel=1e-12)
        assert rate_w == pytest.approx(expected_w, rel=1e-10, abs=1e-12)
        expected_v = sum(float(sympy.diff(alpha_v, v).subs(point)) * d
                         for v, d in zip(variables[:4], direction[:4]))
        _, rate_v = law.alpha_v_and_rate(point[x], point[y], point[p], point[vd],
                                         *direction[:4], g)
        assert rate_v == pytest.approx(expected_v, rel=1e-10, abs=1e-12)


def test_k_bound_for_the_papers_gains():
    assert GAINS.check_k_bound(1.0) == pytest.approx(0.6)
    assert GAINS.check_k_bound(0.0) == pytest.approx(0.1)
    ts = np.linspace(0, 100, 10001)
    v_d = 0.5 * (np.tanh(20 - ts) + 1)
    k = GAINS.lambda1 * v_d + GAINS.lambda2 * np.cos(GAINS.lambda3 * ts)
    assert np.abs(k).max() < 1.0


def test_gains_that_break_the_k_bound_are_rejected():
    with pytest.raises(ValueError, match='lambda1'):
        ControllerGains(lambda1=1.0).check_k_bound(1.0)


@pytest.mark.parametrize('name', ['c1', 'c2', 'c3', 'c4', 'delta_v', 'delta_w', 'lambda1',
                                  'lambda2', 'lambda3'])
@pytest.mark.parametrize('value', [0.0, -1.0, math.nan])
def test_bad_gains_are_rejected_by_name(name, value):
    with pytest.raises(ValueError, match=name):
        ControllerGains(**{name: value})


def test_non_finite_input_is_named():
    ref = ReferenceSample(0, 0, 0, 0.5, 0, 0, 0, 0)
    with pytest.raises(ValueError, match='w_hat'):
        law.control_law(0.0, (1.0, 0.0, 0.0), 0.0, math.nan, ref, GAINS, MODEL)
    with pytest.raises(ValueError, match='v_d_dot'):
        law.control_law(0.0, (1.0, 0.0, 0.0), 0.0, 0.0, ref._replace(v_d_dot=math.inf), GAINS,
                        MODEL)


def test_k_out_of_range_at_run_time_is_named():
    ref = ReferenceSample(0, 0, 0, 3.0, 0, 0, 0, 0)
    with pytest.raises(ValueError, match='k\\(t\\)'):
        law.control_law(0.0, (1.0, 2.0, 0.0), 0.0, 0.0, ref, GAINS, MODEL)
