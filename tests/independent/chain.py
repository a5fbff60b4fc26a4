"""What lies between the PLC's table and the written record, written from the specs and docs alone.

Input side: the valve voltages. Either the spec's ideal hold (both channels take sample
floor(t / T_s) at once), or a free-running D/A module that converts its channels in turn:
channel k (valve 1 is channel 0, valve 2 channel 1) is converted at

    t = phi + k t_c + j T_m,   T_m = channels * t_c,   j = 0, 1, 2, ...

taking the sample the PLC wrote last and holding it; before its first conversion a channel
holds 0 V (homing). phi is the module's phase against the PLC; free-running means it is
unknown, so by default it is drawn per run.

Output side, in this order: the true motion (x, v or a on the integrator's grid) plus creep
and settling of the piston's mean position, through the sensor mount's resonance
H(s) = w^2 / (s^2 + 2 zeta w s + w^2), times the sensor gain, delayed by the measurement delay,
sampled by a clock off by some ppm (the file states the nominal rate), plus mains hum, plus
white noise of a stated level.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import cont2discrete, lfilter, ss2tf

from tests.independent.physics import FULL_SCALE_COUNTS, FULL_SCALE_V


def _held_counts(table: np.ndarray, n_run: int, sample_idx: np.ndarray) -> np.ndarray:
    """The count the PLC has written at sample index ``sample_idx`` (0 outside the run)."""
    inside = (sample_idx >= 0) & (sample_idx < n_run)
    return np.where(inside, table[np.mod(sample_idx, table.size)], 0)


def stage_times(steps: int, h: float) -> list[np.ndarray]:
    """The three RK4 stage positions per step: start (just after), middle, end (just before)."""
    k = np.arange(steps) * h
    eps = 1e-9 * h
    return [k + eps, k + 0.5 * h, k + h - eps]


def valve_voltages(times: np.ndarray, table: np.ndarray, n_run: int, mode: str, Ts: float,
                   dac: dict | None, phase: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(u1, u2) [V] at ``times`` for one run. ``dac``: None (ideal hold) or
    {"conversion_time": t_c, "channels": n}; ``phase``: the module's phase phi [s]."""
    volts_per_count = FULL_SCALE_V / FULL_SCALE_COUNTS
    if not dac or not dac.get("conversion_time"):
        c = _held_counts(table, n_run, np.floor(times / Ts).astype(int)) * volts_per_count
        out = [c, c if mode == "dual" else np.zeros_like(c)]
        return out[0], out[1]
    tc = float(dac["conversion_time"])
    channels = int(dac.get("channels", 2))
    if channels < 2:
        raise ValueError("the D/A module needs two active channels (one per valve)")
    tm = channels * tc
    out = []
    for ch in range(2):
        j = np.floor((times - phase - ch * tc) / tm)
        t_conv = phase + ch * tc + j * tm
        counts = _held_counts(table, n_run, np.floor(t_conv / Ts + 1e-9).astype(int))
        counts = np.where(j >= 0, counts, 0)
        out.append(counts * volts_per_count)
    if mode != "dual":
        out[1] = np.zeros_like(out[1])
    return out[0], out[1]


def creep(t: np.ndarray, quantity: str, spec: dict | None) -> np.ndarray:
    """The drift of the piston's mean position d(t) = rate t + settle (1 - exp(-t / tau)),
    as the record's quantity sees it (d, d' or d'')."""
    if not spec:
        return np.zeros_like(t)
    rate, settle, tau = float(spec.get("rate", 0.0)), float(spec.get("settle", 0.0)), float(spec.get("tau", 1.0))
    e = np.exp(-t / tau)
    if quantity == "displacement":
        return rate * t + settle * (1.0 - e)
    if quantity == "velocity":
        return rate + settle / tau * e
    return -settle / tau**2 * e


def mount_resonance(t: np.ndarray, s: np.ndarray, spec: dict | None) -> np.ndarray:
    """The signal through the mount's second-order resonance, starting at rest. Discretised on the
    (uniform) grid t by the bilinear transform: at a drive harmonic f << f_n it is H(j 2 pi f) to
    O((2 pi f h)^2 (f / f_n)^2); a first-order hold would attenuate by sinc^2(f h) (3e-4 at 50 Hz, h = 0.2 ms)."""
    if not spec:
        return s
    w = 2 * math.pi * float(spec["frequency"])
    z = float(spec.get("damping", 0.05))
    dt = float(t[1] - t[0])
    A, B, C, D, _ = cont2discrete((np.array([[0.0, 1.0], [-w * w, -2 * z * w]]), np.array([[0.0], [w * w]]),
                                   np.array([[1.0, 0.0]]), np.array([[0.0]])), dt, method="bilinear")
    num, den = ss2tf(A, B, C, D)
    return lfilter(num[0], den, s - s[0]) + s[0]


def hum(t: np.ndarray, amplitude: float, spec: dict, phase: float) -> np.ndarray:
    """Mains hum: amplitude * sum_k a_k sin(2 pi k f_mains t + k phase)."""
    f = float(spec.get("frequency", 50.0))
    out = np.zeros_like(t)
    for k, ak in enumerate(spec.get("harmonics", (1.0,)), start=1):
        out += ak * np.sin(2 * math.pi * k * f * t + k * phase)
    return amplitude * out


def record(t_fine: np.ndarray, s_fine: np.ndarray, *, quantity: str, duration: float, sample_rate: float,
           chain: dict, gain: float, delay: float, rng: np.random.Generator, run_phase: float,
           noise: tuple[float, float]) -> tuple[np.ndarray, dict]:
    """The record's values (SI) and what was put into them (hum amplitude, noise sigma)."""
    s = s_fine + creep(t_fine, quantity, chain.get("creep"))
    s = mount_resonance(t_fine, s, chain.get("resonance")) * gain
    n = int(round(duration * sample_rate))
    fs_true = sample_rate * (1.0 + 1e-6 * float(chain.get("clock_ppm", 0.0)))
    trig = 1e-3 * float(chain.get("trigger_delay_ms", 0.0))
    t = trig + np.arange(n) / fs_true
    ts = t - delay
    if ts[-1] > t_fine[-1]:
        raise ValueError("the integrated trajectory ends before the record does")
    # the rig is at rest before its grid starts (t_fine[0] >= 0 is within one step of 0)
    spline = CubicSpline(np.concatenate([[0.0], t_fine]) if t_fine[0] > 1e-9 else t_fine,
                         np.concatenate([[s[0]], s]) if t_fine[0] > 1e-9 else s)
    rest = s[0]
    values = np.where(ts >= 0, spline(np.maximum(ts, 0.0)), rest)
    info: dict = {}
    clean_std = float(np.std(values))
    spec = chain.get("hum")
    if spec:
        amp = float(spec["amplitude"]) if "amplitude" in spec else float(spec["relative"]) * clean_std
        values = values + hum(t, amp, spec, run_phase)
        info["hum_amplitude"] = amp
        info["hum_phase"] = run_phase
    rel, absolute = noise
    sigma = rel * clean_std + absolute
    if sigma > 0:
        values = values + rng.normal(0.0, sigma, n)
    info["noise_sigma"] = sigma
    info["clean_std"] = clean_std
    return values, info
