"""Independent reference values for the `fdd` crate's observer-design tests.

For each case below this script computes, for the DC-motor model
(states x = [Ia (A), omega (rad/s)], input u (V), output y = omega)

    A = [[-R/L, -Kb/L], [Kt/J, -B/J]],  B = [[1/L], [0]],  C = [[0, 1]],  D = [[0]]

(note -B/J; the paper misprints it as +B/J):

* Ad, Bd   -- zero-order-hold discretization at period Ts,
              scipy.signal.cont2discrete((A, B, C, D), Ts, method='zoh');
* L        -- observer gain placing eig(Ad - L C) at the requested z-plane
              poles (s-plane poles are mapped by z = exp(s Ts)):
              control.place(Ad.T, C.T, poles).T, cross-checked against
              control.acker(Ad.T, C.T, poles).T to 1e-9 relative; for repeated
              poles control.acker only (place_poles rejects them);
* plant_poles_s    -- numpy.linalg.eigvals(A);
* observer_poles_z -- numpy.linalg.eigvals(Ad - L C), checked against the
              requested poles (for repeated poles via the characteristic
              polynomial, since a defective eigenvalue is only computable to
              ~sqrt(eps));
* sensor_bias_gain -- g = 1 - C (I - Ad + L C)^{-1} L;
* steady_state     -- x_ss = -A^{-1} B u at the case's voltage.

and, in ramp.json, the paper's incipient scenario on a noise-free plant equal to
the model: the residual of a sensor ramp f[k] = s (t[k] - t0) for t[k] >= t0 (0
before) through the observer's error system

    e[k+1] = (Ad - L C) e[k] - L f[k],   r[k] = C e[k] + f[k],   e[0] = 0,

simulated with scipy.signal.dlsim, and the first tick at which r leaves the band
(the tick a band with raise_after = 1 raises at), with the residual on either
side of the crossing to show it is not a rounding-close call.

poles_s / poles_z are the requested poles in the order given; plant_poles_s and
observer_poles_z are sorted by real part, then imaginary part. Complex numbers are
written as [re, im]. Output: designs.json next to this script (a JSON list,
floats at full repr precision). Run from the repo root:

    python3 crates/fdd/tests/reference/make_reference.py

Generated with Python 3.11.7, numpy 2.4.6, scipy 1.17.1, python-control 0.10.2.
"""
import json
import pathlib

import control
import numpy as np
from scipy.signal import cont2discrete, dlsim

PAPER = dict(R=2.4021, L=0.0197991, Kb=1.0452, Kt=1.04, J=0.076058, B=0.069858)
OTHER = dict(R=1.2, L=0.005, Kb=0.05, Kt=0.05, J=0.0002, B=0.00001)

# (name, motor, Ts, poles_s, poles_z)
CASES = [
    ("paper_s_-15_-115", PAPER, 0.005, [-15, -115], None),
    ("paper_s_-20_-120", PAPER, 0.005, [-20, -120], None),
    ("paper_z_0.9_0.5", PAPER, 0.005, None, [0.9, 0.5]),
    ("paper_s_complex", PAPER, 0.005, [-30 + 10j, -30 - 10j], None),
    ("paper_z_complex", PAPER, 0.005, None, [0.8 + 0.1j, 0.8 - 0.1j]),
    ("paper_ts_1ms", PAPER, 0.001, [-25, -200], None),
    ("other_motor", OTHER, 0.002, [-100, -400], None),
    ("paper_z_repeated", PAPER, 0.005, None, [0.7, 0.7]),
]
VOLTAGE = 6.0
RTOL = 1e-9


def sort_c(values):
    return sorted((complex(v) for v in values), key=lambda z: (z.real, z.imag))


def cpairs(values):
    return [[complex(z).real, complex(z).imag] for z in values] if values is not None else None


def close(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return np.all(np.abs(a - b) <= RTOL * np.maximum(np.abs(a), np.abs(b)))


def design(name, m, ts, poles_s, poles_z):
    A = np.array([[-m["R"] / m["L"], -m["Kb"] / m["L"]], [m["Kt"] / m["J"], -m["B"] / m["J"]]])
    B = np.array([[1 / m["L"]], [0.0]])
    C = np.array([[0.0, 1.0]])
    Ad, Bd, *_ = cont2discrete((A, B, C, np.zeros((1, 1))), ts, method="zoh")

    z = np.exp(np.array(poles_s, dtype=complex) * ts) if poles_s is not None else np.array(poles_z, dtype=complex)
    if np.all(z.imag == 0):
        z = z.real
    repeated = len(set(sort_c(z))) < len(z)
    L = np.asarray(control.acker(Ad.T, C.T, z)).T.reshape(2, 1)  # acker returns 1-D
    if not repeated:
        L_place = np.asarray(control.place(Ad.T, C.T, z)).T.reshape(2, 1)
        assert close(L_place, L), (name, L_place, L)
        L = L_place

    F = Ad - L @ C
    obs = np.linalg.eigvals(F)
    if repeated:  # defective eigenvalue: compare characteristic polynomials instead
        assert close(np.poly(F), np.real(np.poly(z))), (name, np.poly(F), np.poly(z))
    else:
        assert np.allclose(sort_c(obs), sort_c(z), rtol=RTOL, atol=0), (name, obs, z)
    g = 1.0 - (C @ np.linalg.solve(np.eye(2) - F, L)).item()
    x_ss = -np.linalg.solve(A, B).ravel() * VOLTAGE

    return {
        "name": name,
        "motor": {
            "resistance_ohm": m["R"],
            "inductance_h": m["L"],
            "back_emf_v_s_per_rad": m["Kb"],
            "torque_constant_nm_per_a": m["Kt"],
            "inertia_kg_m2": m["J"],
            "damping_nm_s_per_rad": m["B"],
        },
        "period_s": ts,
        "poles_s": cpairs(poles_s),
        "poles_z": cpairs(poles_z),
        "voltage_v": VOLTAGE,
        "A": A.tolist(), "B": B.tolist(), "C": C.tolist(),
        "Ad": Ad.tolist(), "Bd": Bd.tolist(), "L": L.tolist(),
        "plant_poles_s": cpairs(sort_c(np.linalg.eigvals(A))),
        "observer_poles_z": cpairs(sort_c(obs)),
        "sensor_bias_gain": g,
        "steady_state": x_ss.tolist(),
    }


# The incipient scenario of crates/fdd/src/scenario.rs, in the band of the fdd
# scenario tests (+-0.05 rad/s, raise_after = 1), for 10 s at 5 ms.
RAMP = dict(case="paper_s_-15_-115", slope_per_s=0.12, start_s=3.0, upper=0.05, duration_s=10.0)


def ramp(designs):
    d = next(x for x in designs if x["name"] == RAMP["case"])
    Ad, L, C = np.array(d["Ad"]), np.array(d["L"]), np.array(d["C"])
    ts = d["period_s"]
    n = int(round(RAMP["duration_s"] / ts))
    t = np.arange(n) * ts
    k0 = int(round(RAMP["start_s"] / ts))
    f = np.where(np.arange(n) >= k0, RAMP["slope_per_s"] * (t - RAMP["start_s"]), 0.0)
    _, r, _ = dlsim((Ad - L @ C, -L, C, np.ones((1, 1)), ts), f.reshape(-1, 1))
    r = r.ravel()
    crossing = int(np.argmax(r > RAMP["upper"]))
    assert r[crossing] > RAMP["upper"] and np.all(r[:crossing] <= RAMP["upper"])
    return {
        **RAMP,
        "period_s": ts,
        "start_tick": k0,
        "crossing_tick": crossing,
        "delay_s": (crossing - k0) * ts,
        "r_before": float(r[crossing - 1]),
        "r_at": float(r[crossing]),
        "r_end": float(r[-1]),
    }


if __name__ == "__main__":
    designs = [design(*case) for case in CASES]
    out = pathlib.Path(__file__).with_name("designs.json")
    out.write_text(json.dumps(designs, indent=1) + "\n")
    print(f"wrote {len(designs)} cases to {out}")
    out = pathlib.Path(__file__).with_name("ramp.json")
    r = ramp(designs)
    out.write_text(json.dumps(r, indent=1) + "\n")
    print(f"wrote the incipient crossing to {out}: tick {r['crossing_tick']}, delay {r['delay_s']} s")
    d = designs[0]
    for key in ("Ad", "Bd", "L", "sensor_bias_gain"):
        print(f"{d['name']} {key} = {d[key]}")
