"""The diagnosis' candidate fits run on rig.model's executors (issues 13 and 16).

One sweep with two hidden causes, measured on the emulated rig, is diagnosed
twice: on the local executor (the default) and on a Dask executor over a small
in-process ``distributed.LocalCluster`` (2 worker threads, in-process transport, no
mocks). Both executors cut the runs into the same blocks, so the diagnosis
must be the same to the last digit: verdict, causes, values, intervals,
ambiguous sets, the search's every step. The candidates are restricted to a
few causes to keep the test short; the search still fits sets of two.
"""

from __future__ import annotations

import distributed
import pytest

from rig.diagnose.diagnosis import diagnose
from rig.diagnose.executor import current_executor
from rig.diagnose.load import load_sweep
from rig.model.executor import DaskExecutor, LocalExecutor
from rig.model.params import load_params
from tests.diagnose_cases import SMALL_GRID
from tests.sweep_factory import emulator_sweep, grid

CAUSES = ["valve_mismatch", "friction", "valve_dynamics", "junction_loss", "sensor_gain"]
HIDDEN = {"valve2_gain_ratio": 0.8, "coulomb_friction": 180.0}


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    folder = emulator_sweep(tmp_path_factory.mktemp("dask") / "sweep", HIDDEN, 3, points=grid(**SMALL_GRID))
    return load_sweep(folder)


def _without_timing(d) -> dict:
    out = d.to_dict()
    out.pop("timing")
    return out


def test_a_diagnosis_on_a_dask_cluster_is_the_local_one(sweep):
    params = load_params()
    local = diagnose(sweep, params, causes=CAUSES)
    assert local.timing["executor"]["kind"] == "local" and isinstance(current_executor(), LocalExecutor)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None, silence_logs=40) as cluster:
        with DaskExecutor(cluster.scheduler_address) as ex:
            on_cluster = diagnose(sweep, params, causes=CAUSES, executor=ex)
            tasks = cluster.scheduler.task_prefixes.get("run_chunk")  # the key prefix of rig.model.executor._run_chunk
            ran = 0 if tasks is None else sum(tasks.state_counts.values())
    assert on_cluster.timing["executor"]["kind"] == "dask"
    assert ran > 10, f"only {ran} model tasks ran on the cluster"  # the fits went there, not to the local cores
    assert isinstance(current_executor(), LocalExecutor)  # the cluster was used for that diagnosis only
    assert local.verdict in ("explained", "partly_explained"), local.decision["rule"]
    assert {c["cause"] for c in local.causes} == {"valve_mismatch", "friction"}
    assert _without_timing(on_cluster) == _without_timing(local)  # every number, not close


def test_an_unreachable_cluster_is_a_one_line_error(sweep):
    from rig.errors import RigError

    with pytest.raises(RigError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        diagnose(sweep, load_params(), causes=CAUSES, cluster="tcp://127.0.0.1:9")
