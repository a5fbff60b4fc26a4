"""The diagnosis' fallback when the final fit makes a metric worse (rig.diagnose.diagnosis._fallback)."""

from __future__ import annotations


def test_the_fallback_never_takes_a_fit_made_on_other_runs(monkeypatch):
    """When the final fit makes a metric worse, the diagnosis falls back to the best earlier fit
    that passes the rules. A fit made before suspect runs went back in holds harmonics for
    fewer runs than the ones compared now: it must be passed over, whatever its residual (it
    once crashed a rates run with an IndexError, and with zip() it would be compared on the
    wrong runs)."""
    from types import SimpleNamespace

    from rig.diagnose import diagnosis

    fit_runs = ["run a", "run b", "run c"]

    def fit(name, w, n_runs):
        ev = SimpleNamespace(valid=True, harmonics=[f"{name} h{i}" for i in range(n_runs)])
        return SimpleNamespace(name=name, k=1, ev=ev, validated_w=lambda: w)

    final = fit("final", 0.5, 3)
    on_fewer_runs = fit("before the suspects went back", 0.1, 2)  # the best residual, on other runs
    on_these_runs = fit("on these runs", 0.9, 3)
    baseline = SimpleNamespace(validated_w=lambda: 5.0)
    res = SimpleNamespace(tried=[final, on_fewer_runs, on_these_runs], baseline=baseline)
    search = SimpleNamespace(bic=lambda f: 0.0 if f is baseline else -100.0)  # each fit far better by BIC
    compared = []
    monkeypatch.setattr(diagnosis, "worsened_metrics", lambda runs, b, h: compared.append(len(h)) or [])
    assert diagnosis._fallback(res, search, fit_runs, ["b"] * 3, final) is on_these_runs
    assert compared == [3]  # the fit on other runs was never compared
