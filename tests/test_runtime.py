"""cyclerail.runtime: the one-thread XLA pool for long sequential runs (fresh processes)."""

import json
import os
import subprocess
import sys

import pytest

_CHILD = r"""
import json, os, sys
import cyclerail as cr
from cyclerail import runtime, simulation
from jax._src import xla_bridge
out = {"client_after_import": bool(xla_bridge.backends_are_initialized())}
full = sorted(os.sched_getaffinity(0))
out["made"] = runtime.serial_cpu_runtime()
out["again"] = runtime.serial_cpu_runtime()
out["is_serial"] = runtime.is_serial()
out["full"] = full
out["main_mask"] = sorted(os.sched_getaffinity(0))
out["thread_masks"] = sorted({tuple(sorted(os.sched_getaffinity(int(t)))) for t in os.listdir("/proc/self/task")})
out["workers"] = simulation.default_workers()
import jax.numpy as jnp
out["value"] = float(jnp.sum(jnp.sqrt(jnp.arange(10.0))))
print("CHILD " + json.dumps(out))
"""

_LATE = r"""
import json
import jax.numpy as jnp
import cyclerail as cr
jnp.ones(3).block_until_ready()  # the client exists now: too late to size its pool
print("CHILD " + json.dumps({"made": cr.runtime.serial_cpu_runtime(), "is_serial": cr.runtime.is_serial()}))
"""


def _child(code):
    env = {k: v for k, v in os.environ.items() if k != "CYCLERAIL_WORKERS"}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads([ln for ln in p.stdout.splitlines() if ln.startswith("CHILD ")][-1].split(" ", 1)[1])


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")
def test_serial_runtime_in_a_fresh_process():
    d = _child(_CHILD)
    # importing cyclerail runs no JAX computation, so the pool can still be chosen after it
    assert d["client_after_import"] is False
    if len(d["full"]) == 1:  # one usable core: nothing to gain, nothing changed
        assert d["made"] is False and d["is_serial"] is False
        return
    assert d["made"] is True and d["again"] is True and d["is_serial"] is True
    # every thread, XLA's included, has the process's full mask back
    assert d["main_mask"] == d["full"]
    assert d["thread_masks"] == [d["full"]]
    # XLA runs one program at a time there: a batch is not split over threads
    assert d["workers"] == 1
    assert d["value"] == pytest.approx(sum(k ** 0.5 for k in range(10)), rel=1e-15)


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")
def test_serial_runtime_after_a_computation_changes_nothing():
    d = _child(_LATE)
    assert d == {"made": False, "is_serial": False}


def test_cli_single_mean_value_run_uses_the_serial_runtime(tmp_path):
    """``cyclerail simulate --model mean-value --inputs`` (one sequential run, the drive-cycle case)
    makes the CPU client with a one-thread pool before its first computation, although the option
    check reads the inputs file into JAX arrays first, and records it with what the file does not
    hold (its name, the initial rail pressure, the fuel temperature given); a ``--points`` batch
    does not."""
    env = {k: v for k, v in os.environ.items() if k != "CYCLERAIL_WORKERS"}
    env["JAX_COMPILATION_CACHE_DIR"] = str(tmp_path / "cache")  # not the user's ~/.cache
    out = tmp_path / "mv"
    inp = tmp_path / "in.csv"
    inp.write_text("time_s,engine_speed_rpm,imv_current_A,injection_time_ms\n0,1500,1.3,2\n0.05,1600,1.3,2\n")
    r = subprocess.run([sys.executable, "-m", "cyclerail", "simulate", "--model", "mean-value", "--inputs", str(inp),
                        "--rail-pressure-bar", "1500", "--fuel-temperature-C", "60",
                        "--no-plots", "--out", str(out)], capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    js = json.loads((out / "summary.json").read_text())
    run = js["run"]
    assert (run["inputs"], run["initial_rail_pressure_bar"], run["fuel_temperature_C"]) == (str(inp), 1500.0, 60.0)
    # without --params: the mean-value model's shipped calibration, with the leakage law it was fitted with
    assert run["parameters"] == "xpi_calibrated_linear" and js["leakage_model"].startswith("linear")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
    assert run["xla_cpu_pool"] == ("one thread" if cores > 1 else "default")
