"""How credible a run's tee is: the largest tee ratio and main-pipe velocity head it reached.

The closed form of spec §3 is exact for a lossless tee; how far a result leans on that
assumption is set by two numbers of the run (docs/model.md, "The tee's margin"):

- ``eps``: eps = (C_d W |x_v| / A_p)^2 = k_b C^2 of each valve at its largest effective opening
  in the run (the spool as it moved: the command, through the spool lag and the overlap), the
  ratio of the branch's velocity head to its orifice's own drop. Refused beyond TEE_EPS_MAX,
  credible to TEE_EPS_CREDIBLE.
- ``head``: the main pipe's velocity head k_b S_j^2 as a fraction of p_s - p_j, at the worst
  sample of the run and chamber. From the closed form, k_b S^2 / (p_s - p_j) =
  k_b G^2 / (1 + k_m G^2) times Delta p / sqrt(Delta p^2 + p_tr^2) (the orifice's
  regularisation, 1 except within a few p_tr of no drop); the first factor, a function of the
  openings alone, is what is reported: the fraction itself where the drop is large, an upper
  bound where it is not. One valve alone gives head = eps; two equal valves 4 eps/(1 + 3 eps).
  Credible to TEE_HEAD_CREDIBLE.

The ideal-superposition runs have no tee: both numbers are 0 for them.
The openings are evaluated at the PLC sample boundaries (with a spool lag the spool moves
monotonically towards each held command, so a single valve's largest opening is at one of them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.errors import ConfigError
from rig.model.params import TEE_EPS_CREDIBLE, TEE_HEAD_CREDIBLE, RigParams

COUNTS_TO_VOLTS = 10.0 / 27648.0


@dataclass(frozen=True)
class TeeCredibility:
    eps: float  # largest tee ratio of either valve in the run
    head: float  # largest main-pipe velocity head / (p_s - p_j), either chamber

    @property
    def credible(self) -> bool:
        return self.eps <= TEE_EPS_CREDIBLE and self.head <= TEE_HEAD_CREDIBLE

    @property
    def flags(self) -> list[str]:
        out = []
        if self.eps > TEE_EPS_CREDIBLE:
            out.append(f"tee ratio eps {self.eps:.3f} > {TEE_EPS_CREDIBLE:g}")
        if self.head > TEE_HEAD_CREDIBLE:
            out.append(f"main-pipe velocity head {self.head:.3f} of p_s - p_j > {TEE_HEAD_CREDIBLE:g}")
        return out

    def as_dict(self) -> dict:
        return {"tee_eps": round(self.eps, 6), "tee_head": round(self.head, 6), "credible": self.credible,
                "eps_credible": TEE_EPS_CREDIBLE, "head_credible": TEE_HEAD_CREDIBLE, "flags": self.flags}


def combine(items) -> TeeCredibility:
    """The worst of several runs (a point's single and dual runs)."""
    items = list(items)
    return TeeCredibility(max((c.eps for c in items), default=0.0), max((c.head for c in items), default=0.0))


def _spool(target: np.ndarray, lag: float, ts: float, x0: float) -> tuple[np.ndarray, np.ndarray]:
    """The spool at the N + 1 sample boundaries, as (left limit, right limit): without a lag the
    command held over the sample before and after each boundary; with one, its exact first-order
    lag (x_{n+1} = u_n + (x_n - u_n) e^{-T_s/tau}, continuous, so both limits are the same)."""
    if target.size == 0:
        return target, target
    if lag <= 0.0:
        return np.concatenate([target[:1], target]), np.concatenate([target, target[-1:]])
    from scipy.signal import lfilter

    a = math.exp(-ts / lag)
    z, _ = lfilter([1.0 - a], [1.0, -a], target, zi=[a * x0])
    x = np.concatenate([[x0], z])
    return x, x


def _effective(x: np.ndarray, xd: float) -> np.ndarray:
    return x if xd == 0.0 else np.sign(x) * np.maximum(np.abs(x) - xd, 0.0)


def run_credibility(p: RigParams, u1_counts, u2_counts, ideal: bool = False,
                    spool0: tuple[float, float] = (0.0, 0.0)) -> TeeCredibility:
    """eps and head of one run that plays ``u1_counts``, ``u2_counts`` (one INT per PLC sample)."""
    if ideal:
        return TeeCredibility(0.0, 0.0)
    kv = p.valve_gain * COUNTS_TO_VOLTS
    t1 = kv * np.asarray(u1_counts, dtype=np.float64)
    t2 = p.valve2_gain_ratio * kv * np.asarray(u2_counts, dtype=np.float64)
    a_p = p.tee_area
    k_or = p.discharge_coefficient * p.area_gradient * math.sqrt(2.0 / p.density)
    kb = p.density / (2.0 * a_p * a_p)
    km = (1.0 + p.junction_loss) * kb
    eps = head = 0.0
    # both valves' openings at each boundary, once from its left and once from its right
    for x1, x2 in zip(_spool(t1, p.valve_time_constant, p.plc_period, spool0[0]),
                      _spool(t2, p.valve_time_constant + p.valve2_lag, p.plc_period, spool0[1])):
        e1, e2 = _effective(x1, p.spool_overlap), _effective(x2, p.spool_overlap)
        if e1.size == 0:
            continue
        c1, c2 = k_or * np.abs(e1), k_or * np.abs(e2)
        eps = max(eps, float(kb * c1.max() ** 2), float(kb * c2.max() ** 2))
        for sign in (1.0, -1.0):  # chamber 1 is fed by openings > 0, chamber 2 by openings < 0
            head = max(head, _head(np.where(sign * e1 > 0.0, c1, 0.0), np.where(sign * e2 > 0.0, c2, 0.0),
                                   kb, km, p.confluence_coefficient))
    return TeeCredibility(eps, head)


def _head(ca: np.ndarray, cb: np.ndarray, kb: float, km: float, alpha: float) -> float:
    """The largest k_b G^2 / (1 + k_m G^2) of a chamber fed through conductances ca, cb (0 = not
    feeding), with the paper variant's confluence loss in its split form (rig.model.kernel._feed)."""
    if alpha != 1.0:
        qa = ca / np.sqrt(1.0 - kb * ca * ca)
        qb = cb / np.sqrt(1.0 - kb * cb * cb)
        both = (ca > 0.0) & (cb > 0.0)
        split = np.where(both, (qa - qb) ** 2 / np.where(both, qa * qa + qb * qb, 1.0), 1.0)
        a_eff = alpha + (1.0 - alpha) * split
        ca, cb = a_eff * ca, a_eff * cb
    g = ca / np.sqrt(1.0 - kb * ca * ca) + cb / np.sqrt(1.0 - kb * cb * cb)
    return float(np.max(kb * g * g / (1.0 + km * g * g)))


def _merged_flow(p: RigParams, u1: float, u2: float, p1: float) -> float:
    """The kernel's net valve flow into chamber 1 [m^3/s] at x = v = 0, chamber 1 at ``p1``."""
    from rig.model import kernel as K
    from rig.model.simulate import param_vector

    s = np.zeros(K.N_STATE)
    s[K.P1], s[K.P2], s[K.PSUP] = p1, p1, p.supply_pressure
    ds = np.zeros(K.N_STATE)
    K.rhs(s, u1, u2, param_vector(p), False, ds)
    return float(ds[K.P1] * (p.dead_volume + p.cap_area * p.stroke / 2) / p.bulk_modulus)


def _former_confluence(p: RigParams, u1: float, u2: float, p1: float) -> float:
    """The former law, for comparison: alpha C_i on both valves at any second opening."""
    k_or = p.discharge_coefficient * p.area_gradient * math.sqrt(2.0 / p.density) * p.valve_gain
    kb = p.density / (2.0 * p.tee_area**2)
    cs = [k_or * u1, k_or * p.valve2_gain_ratio * u2]
    if all(c > 0 for c in cs):
        cs = [p.confluence_coefficient * c for c in cs]
    g = sum(c / math.sqrt(1.0 - kb * c * c) for c in cs if c > 0)
    dp = p.supply_pressure - p1
    r = dp / math.sqrt(math.sqrt(dp * dp + p.orifice_transition**2))
    return g * r / math.sqrt(1.0 + (1.0 + p.junction_loss) * kb * g * g)


def main(argv=None) -> int:
    """``python -m rig.model.tee``: the figures of docs/model.md's "The tee's margin" and
    "The paper variant" (the margin for valve spread; the merged flow as valve 2 opens)."""
    from rig.model.params import TEE_EPS_MAX, load_params, make_params

    base = load_params()
    print(f"tee margin: eps <= {TEE_EPS_MAX:g}; the defaults' eps {base.tee_epsilon:.3f}")
    print(f"  {'change (alone)':24s} {'eps':>6s} {'1/(1-eps)':>9s}  admitted")
    for name, key, value in (("g2 = 0.85", "valve2_gain_ratio", 0.85), ("g2 = 1.15", "valve2_gain_ratio", 1.15),
                             ("K_v -10 %", "valve_gain", 0.9e-4), ("K_v +10 %", "valve_gain", 1.1e-4),
                             ("bore +10 %", "tee_bore", 2.75e-3), ("bore -10 %", "tee_bore", 2.25e-3),
                             ("g2 = 1.28", "valve2_gain_ratio", 1.28)):
        x = {**base.model_dump(), key: value}
        eps = RigParams.model_construct(**x).tee_epsilon
        try:
            make_params(x)
            ok = "yes"
        except ConfigError:
            ok = "REFUSED"
        print(f"  {name:24s} {eps:6.3f} {1 / (1 - eps):9.2f}  {ok}")
    from rig.model.paper import paper_variant_params

    pv = paper_variant_params(base)
    print(f"\nmerged flow into chamber 1 at 3 MPa, valve 1 at 10 V, paper variant (alpha = "
          f"{pv.confluence_coefficient:g}, d_p = {pv.tee_bore * 1e3:g} mm) [L/min]")
    print(f"  {'u2 [V]':>8s} {'split form':>10s} {'former':>8s}")
    for u2 in (0.0, 1e-5, 0.1, 1.0, 2.0, 3.0, 5.0, 7.0, 10.0):
        print(f"  {u2:8g} {_merged_flow(pv, 10.0, u2, 3e6) * 6e4:10.3f} {_former_confluence(pv, 10.0, u2, 3e6) * 6e4:8.3f}")
    print("\nsmallest alpha for which the merged flow rises monotonically as valve 2 opens (valve 1 at 10 V, 3 MPa):")
    for label, bore in (("spec bore 2.5 mm", 2.5e-3), ("paper bore 2.707 mm", 2.707e-3)):
        lowest = None
        for a in np.arange(1.0, 0.295, -0.01):
            p = base.with_updates(tee_bore=bore, confluence_coefficient=float(round(a, 2)))
            q = [_merged_flow(p, 10.0, u, 3e6) for u in np.linspace(0.0, 10.0, 201)]
            if np.all(np.diff(q) >= 0):
                lowest = float(round(a, 2))
            else:
                break
        print(f"  {label}: alpha >= {lowest}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
