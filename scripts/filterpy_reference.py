#!/usr/bin/env python3
"""Reference run of FilterPy's unscented Kalman filter for locus-robots' UKF.

Writes robots/tests/data/filterpy_ukf.json: a scripted sequence of unicycle wheel-increment
predicts and UWB-style range updates (3-5 of the thesis Table 6.1 anchors), run through
FilterPy 1.4.5's `UnscentedKalmanFilter` + `MerweScaledSigmaPoints` for several
(alpha, beta, kappa) settings, with the state `x` and covariance `P` after every step at full
precision (Python's shortest round-trip float repr). The Rust integration test
`robots/tests/integration.rs` replays the file and asserts agreement; it needs no Python.

Regenerate (from the repository root):

    python3 -m venv /tmp/filterpy-venv
    /tmp/filterpy-venv/bin/pip install filterpy==1.4.5 numpy
    /tmp/filterpy-venv/bin/python scripts/filterpy_reference.py

The functions handed to FilterPy mirror locus-robots exactly:
- fx: the exact-arc unicycle step of `Body::Unicycle` (heading wrapped to (-pi, pi]);
- Q: B E B^T at the prior mean, E = diag(k^2 |L|, k^2 |R|) (thesis (6.7));
- hx: Euclidean ranges to the anchors (`locus_sensors::RangeToPoints`);
- x_mean_fn: weighted mean with the circular mean of the heading; residual_x: wrapped heading;
- sigma-point `subtract`: wrapped heading (the Rust sigma points are wrapped);
- z_mean_fn / residual_z: plain sequential weighted sum / difference (passing functions instead
  of FilterPy's defaults makes FilterPy sum in the same order as the Rust code rather than in a
  BLAS-defined order, which matters for alpha = 1e-3 whose weights are ~1e6);
- the state heading is wrapped after each update (the Rust filter wraps it).

FilterPy 1.4.5 does not redraw sigma points between predict and update: `update()` maps the
points propagated by `predict()` (the shortcut noted under thesis Algorithm 3). The scenarios
with `redraw_sigma_points: true` reproduce later FilterPy sources, which redraw from the
predicted (x, P), by setting `ukf.sigmas_f = points.sigma_points(ukf.x, ukf.P)` before update.
"""

import json
import math
import pathlib

import filterpy
import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

TRACK_WIDTH_M = 0.5
K_SQRT_M = 0.004
RANGE_VARIANCE_M2 = 1e-2
# Thesis Table 6.1.
ANCHORS = [[1.76, -5.3], [-7.2, -5.3], [-7.2, 1.9], [1.9, 1.9], [-1.9, 5.3]]


def wrap(a):
    """locus_worlds::wrap_angle: (-pi, pi], same operations (fmod + sign fix = rem_euclid)."""
    if -math.pi < a <= math.pi:
        return a
    w = math.fmod(a, 2.0 * math.pi)
    if w < 0.0:
        w += 2.0 * math.pi
    if w > math.pi:
        w -= 2.0 * math.pi
    return w


def sinc(u):
    if abs(u) < 1e-3:
        u2 = u * u
        return 1.0 - u2 / 6.0 * (1.0 - u2 / 20.0)
    return math.sin(u) / u


def sinc_prime(u):
    if abs(u) < 0.1:
        u2 = u * u
        return -u / 3.0 * (1.0 - u2 / 10.0 * (1.0 - u2 / 28.0 * (1.0 - u2 / 54.0)))
    return (u * math.cos(u) - math.sin(u)) / (u * u)


def fx(s, dt, left_m, right_m):
    theta = wrap(s[2])
    arc = 0.5 * (left_m + right_m)
    gamma = (right_m - left_m) / TRACK_WIDTH_M
    phi = theta + 0.5 * gamma
    chord = arc * sinc(0.5 * gamma)
    return np.array([s[0] + chord * math.cos(phi), s[1] + chord * math.sin(phi), wrap(theta + gamma)])


def process_noise(x, left_m, right_m):
    arc = 0.5 * (left_m + right_m)
    gamma = (right_m - left_m) / TRACK_WIDTH_M
    half = 0.5 * gamma
    phi = wrap(x[2]) + half
    sp, cp = math.sin(phi), math.cos(phi)
    sc = sinc(half)
    chord = arc * sc
    dchord = 0.5 * arc * sinc_prime(half)
    d_ds = [sc * cp, sc * sp, 0.0]
    d_dg = [dchord * cp - 0.5 * chord * sp, dchord * sp + 0.5 * chord * cp, 1.0]
    b = np.zeros((3, 2))
    for i in range(3):
        b[i, 0] = 0.5 * d_ds[i] - d_dg[i] / TRACK_WIDTH_M
        b[i, 1] = 0.5 * d_ds[i] + d_dg[i] / TRACK_WIDTH_M
    e = np.diag([K_SQRT_M**2 * abs(left_m), K_SQRT_M**2 * abs(right_m)])
    return b @ e @ b.T


def hx(s, anchors):
    out = []
    for a in anchors:
        dx, dy = s[0] - a[0], s[1] - a[1]
        out.append(math.sqrt(dx * dx + dy * dy))
    return np.array(out)


def x_mean(sigmas, wm):
    x = np.zeros(3)
    sum_sin, sum_cos = 0.0, 0.0
    for i in range(len(sigmas)):
        s = sigmas[i]
        x[0] += s[0] * wm[i]
        x[1] += s[1] * wm[i]
        sum_sin += math.sin(s[2]) * wm[i]
        sum_cos += math.cos(s[2]) * wm[i]
    x[2] = math.atan2(sum_sin, sum_cos)
    return x


def residual_x(a, b):
    y = a - b
    y[2] = wrap(y[2])
    return y


def z_mean(sigmas, wm):
    z = np.zeros(sigmas.shape[1])
    for i in range(len(sigmas)):
        z = z + sigmas[i] * wm[i]
    return z


def residual_z(a, b):
    return a - b


def script(rng):
    """The step list: (kind, payload). Wheel increments as read by noisy encoders; ranges
    from a hidden true trajectory plus N(0, nu) noise. The path turns through heading +-pi."""
    truth = np.array([-4.5, -1.8, 2.6])
    steps = []
    plan = []
    for k in range(60):
        # Alternating straight runs and left/right arcs, ~0.05-0.1 m per step.
        if k % 20 < 8:
            left, right = 0.08, 0.08
        elif k % 20 < 14:
            left, right = 0.05, 0.09
        else:
            left, right = 0.09, 0.06
        plan.append((left, right))
    updates_after = {3, 7, 12, 16, 21, 25, 30, 33, 37, 42, 46, 51, 55, 59}
    subsets = [[0, 1, 2, 3, 4], [0, 2, 4], [1, 3, 4, 0], [2, 3, 4]]
    for k, (left, right) in enumerate(plan):
        truth = fx(truth, 0.0, left, right)
        read_l = left + K_SQRT_M * math.sqrt(abs(left)) * rng.standard_normal()
        read_r = right + K_SQRT_M * math.sqrt(abs(right)) * rng.standard_normal()
        steps.append(("predict", (float(read_l), float(read_r))))
        if k in updates_after:
            idx = subsets[k % len(subsets)]
            anchors = [ANCHORS[i] for i in idx]
            z = hx(truth, anchors) + math.sqrt(RANGE_VARIANCE_M2) * rng.standard_normal(len(idx))
            steps.append(("update", (idx, [float(v) for v in z])))
            if k == 30:
                # Two measurements in a row (only meaningful when points are redrawn).
                z2 = hx(truth, anchors) + math.sqrt(RANGE_VARIANCE_M2) * rng.standard_normal(len(idx))
                steps.append(("update", (idx, [float(v) for v in z2])))
    return steps


def run(name, alpha, beta, kappa, redraw, steps):
    points = MerweScaledSigmaPoints(3, alpha=alpha, beta=beta, kappa=kappa, subtract=residual_x)
    ukf = UnscentedKalmanFilter(
        dim_x=3, dim_z=5, dt=0.0, hx=hx, fx=fx, points=points,
        x_mean_fn=x_mean, z_mean_fn=z_mean, residual_x=residual_x, residual_z=residual_z,
    )
    ukf.x = np.array([-4.45, -1.83, 2.62])
    ukf.P = np.array([[0.01, 0.002, 0.0], [0.002, 0.012, 0.001], [0.0, 0.001, 0.02]])
    out = {
        "name": name, "alpha": alpha, "beta": beta, "kappa": kappa, "redraw_sigma_points": redraw,
        "x0": ukf.x.tolist(), "p0": ukf.P.tolist(), "steps": [],
    }
    previous = None
    for kind, payload in steps:
        if kind == "predict":
            left, right = payload
            ukf.Q = process_noise(ukf.x, left, right)
            ukf.predict(left_m=left, right_m=right)
            record = {"kind": "predict", "left_m": left, "right_m": right}
        else:
            if not redraw and previous == "update":
                continue  # FilterPy 1.4.5 would reuse stale points; not a defined behaviour.
            idx, z = payload
            anchors = [ANCHORS[i] for i in idx]
            if redraw:
                ukf.sigmas_f = ukf.points_fn.sigma_points(ukf.x, ukf.P)
            ukf.update(np.array(z), R=np.eye(len(idx)) * RANGE_VARIANCE_M2, anchors=anchors)
            ukf.x[2] = wrap(ukf.x[2])
            record = {"kind": "update", "anchor_indices": idx, "z": z}
        previous = kind
        record["x"] = ukf.x.tolist()
        record["p"] = ukf.P.tolist()
        out["steps"].append(record)
    return out


def main():
    rng = np.random.RandomState(20240611)
    steps = script(rng)
    scenarios = [
        run("filterpy-1.4.5 alpha=0.1 (locus default)", 0.1, 2.0, 0.0, False, steps),
        run("alpha=1 beta=2 kappa=0", 1.0, 2.0, 0.0, False, steps),
        run("alpha=1e-3 beta=2 kappa=0", 1e-3, 2.0, 0.0, False, steps),
        run("alpha=0.5 beta=0 kappa=1, redrawn points", 0.5, 0.0, 1.0, True, steps),
        run("alpha=0.3 beta=2 kappa=-1, redrawn points", 0.3, 2.0, -1.0, True, steps),
    ]
    doc = {
        "generator": "scripts/filterpy_reference.py",
        "filterpy_version": filterpy.__version__,
        "numpy_version": np.__version__,
        "track_width_m": TRACK_WIDTH_M,
        "k_sqrt_m": K_SQRT_M,
        "range_variance_m2": RANGE_VARIANCE_M2,
        "anchors": ANCHORS,
        "scenarios": scenarios,
    }
    path = pathlib.Path(__file__).resolve().parent.parent / "robots" / "tests" / "data" / "filterpy_ukf.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc) + "\n")
    print(f"wrote {path} ({sum(len(s['steps']) for s in scenarios)} steps)")


if __name__ == "__main__":
    main()
