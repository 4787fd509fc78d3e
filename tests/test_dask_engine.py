"""Monte Carlo on dask.distributed: the same counts on every engine and worker count, a worker killed
mid-campaign changes nothing, bad --scheduler values, and nothing left listening afterwards.

Every cluster here is started by the tests themselves on 127.0.0.1 and stopped by them."""

from __future__ import annotations

import json
import os
import signal
import socket
import time

import numpy as np
import psutil
import pytest
from distributed import Client, LocalCluster

from pacgen import backends, cli
from pacgen.analysis import montecarlo as mc

RUNS, STEPS, SEED = 96, 8, 4


def listening_ports() -> set:
    """TCP ports this process or any of its children listens on."""
    procs = [psutil.Process()] + psutil.Process().children(recursive=True)
    ports = set()
    for proc in procs:
        try:
            ports |= {c.laddr.port for c in proc.net_connections("tcp") if c.status == psutil.CONN_LISTEN}
        except psutil.NoSuchProcess:
            pass
    return ports


@pytest.fixture(scope="module", autouse=True)
def nothing_listens_afterwards():
    before = listening_ports()
    yield
    deadline = time.monotonic() + 30
    while listening_ports() - before and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not listening_ports() - before, "a Dask scheduler or worker still listens"
    alive = [p for p in psutil.Process().children(recursive=True) if p.is_running()
             and p.status() != psutil.STATUS_ZOMBIE and "resource_tracker" not in " ".join(p.cmdline())]
    assert not alive, f"a worker process is still running: {[p.cmdline() for p in alive]}"


@pytest.fixture(scope="module")
def cluster():
    """Two single-threaded worker processes with nannies (a killed worker is restarted)."""
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", worker_dashboard_address=None) as c:
        yield c
    for addr in [c.scheduler_address]:
        host, port = addr.rsplit("/", 1)[-1].rsplit(":", 1)
        with socket.socket() as s:
            assert s.connect_ex((host, int(port))) != 0, f"{addr} still accepts connections"


@pytest.fixture(scope="module")
def rti_dir(paper_input, tmp_path_factory):
    return str(backends.build(paper_input, "rti", tmp_path_factory.mktemp("dask_rti")).directory)


@pytest.fixture(scope="module")
def in_process(paper_input, rti_dir):
    return mc.run(paper_input, "rti", runs=RUNS, steps=STEPS, jobs=1, seed=SEED, directory=rti_dir)


def assert_same(a, b):
    """Everything a campaign keeps: counts, each run's violation bits, per-step status counts,
    status, detail and after-fallback counts, and the cost (the same chunks, combined in one order)."""
    assert np.array_equal(a.counts, b.counts) and np.array_equal(a.bits, b.bits)
    assert a.status_steps.keys() == b.status_steps.keys()
    assert all(np.array_equal(a.status_steps[c], b.status_steps[c]) for c in a.status_steps)
    for name in ("status_runs", "fallback_runs", "fallback_steps", "fallback_details", "fallback_detail_runs",
                 "after_fallback"):
        assert getattr(a, name) == getattr(b, name), name
    assert a.mean_cost == b.mean_cost and a.std_cost == b.std_cost


def test_counts_are_the_same_on_every_engine_and_worker_count(paper_input, rti_dir, in_process, cluster):
    assert in_process.counts[1:].sum() > 0                     # the counts are not all zero
    pool = mc.run(paper_input, "rti", runs=RUNS, steps=STEPS, jobs=2, seed=SEED, directory=rti_dir)
    dask = mc.run(paper_input, "rti", runs=RUNS, steps=STEPS, seed=SEED, directory=rti_dir,
                  scheduler=cluster.scheduler_address)
    assert dask.workers == 2 and pool.workers == 2 and in_process.workers == 1
    for run, workers in ((in_process, 0), (pool, 2), (dask, 2)):   # peak memory of each process that ran chunks
        assert run.peak_memory["main_mb"] > 0 and len(run.peak_memory["workers_mb"]) == workers
        assert all(mb > 0 for mb in run.peak_memory["workers_mb"])
    assert_same(in_process, pool)
    assert_same(in_process, dask)
    other = mc.run(paper_input, "rti", runs=RUNS, steps=STEPS, seed=SEED + 1, directory=rti_dir,
                   scheduler=cluster.scheduler_address)
    assert not np.array_equal(other.violated, dask.violated)  # the seed matters


def test_a_worker_killed_mid_campaign_changes_nothing(paper_input, rti_dir, in_process, cluster):
    with Client(cluster) as watcher:
        before = watcher.run(os.getpid)
    killed = {}

    def kill_one(client):
        """Once a worker is busy with a chunk, SIGKILL its process (its nanny starts a new one)."""
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            busy = [w for w, tasks in client.processing().items() if tasks]
            if busy:
                killed["pid"] = before[busy[0]]
                os.kill(killed["pid"], signal.SIGKILL)
                return
            time.sleep(0.01)

    got = mc.run(paper_input, "rti", runs=RUNS, steps=STEPS, seed=SEED, directory=rti_dir,
                 scheduler=cluster.scheduler_address, on_client=kill_one)
    assert "pid" in killed, "no worker became busy"
    assert not psutil.pid_exists(killed["pid"]) or psutil.Process(killed["pid"]).status() == psutil.STATUS_ZOMBIE
    assert_same(in_process, got)
    cluster.wait_for_workers(2, timeout=120)                  # the nanny brought a new worker up
    with Client(cluster) as watcher:
        assert killed["pid"] not in watcher.run(os.getpid).values()


def test_a_campaign_stopped_on_dask_resumes_in_process_to_the_same_result(paper_input, rti_dir, in_process, cluster,
                                                                          tmp_path):
    path = tmp_path / "campaign.npz"
    with pytest.raises(mc.Interrupted) as info:
        mc.run(paper_input, "rti", runs=RUNS, steps=STEPS, seed=SEED, directory=rti_dir,
               scheduler=cluster.scheduler_address, resume=path, on_chunk=lambda part, tally: len(tally.bits) == 3)
    assert 0 < info.value.done < RUNS
    got = mc.run(paper_input, "rti", runs=RUNS, steps=STEPS, jobs=1, seed=SEED, directory=rti_dir, resume=path)
    assert_same(in_process, got)
    assert [s["runs"] for s in got.sessions] == [info.value.done, RUNS - info.value.done]


@pytest.mark.slow
def test_cli_local_cluster_gives_the_counts_of_the_process_pool(capsys):
    argv = ["montecarlo", "paper_input", "--backend", "rti", "--runs", "40", "--steps", "5", "--seed", "2",
            "--json", "--quiet", "--no-per-step"]
    outs = []
    for extra in (["--jobs", "2"], ["--scheduler", "local:2"]):
        cli.main(argv + extra)
        outs.append(json.loads(capsys.readouterr().out))
    pool, dask = outs
    assert pool["engine"] == "process pool" and dask["engine"] == "local:2" and dask["workers"] == 2
    assert [c["worst_step_violations"] for c in pool["constraints"]] == \
        [c["worst_step_violations"] for c in dask["constraints"]]
    assert pool["status_runs"] == dask["status_runs"] and pool["status_steps"] == dask["status_steps"]
    assert pool["mean_cost"] == dask["mean_cost"]
    for out in outs:
        assert out["solve_time_s"] > 0 and out["overhead_ratio"] > 0


@pytest.mark.parametrize("value, says", [("local:0", "N >= 1"), ("local:two", "positive integer"),
                                         ("localhost:8786", "neither local:N nor"), ("8786", "neither local:N nor")])
def test_bad_scheduler_names_itself_and_exits_2_before_building(value, says, capsys, monkeypatch):
    monkeypatch.setattr(backends, "build", lambda *a, **k: pytest.fail("built before checking --scheduler"))
    rc = cli.main(["montecarlo", "paper_input", "--backend", "rti", "--runs", "4", "--scheduler", value])
    err = capsys.readouterr().err
    assert rc == 2 and "--scheduler" in err and says in err and "Traceback" not in err


def test_an_unreachable_scheduler_is_a_clear_error(capsys, monkeypatch):
    with socket.socket() as s:                                 # a free loopback port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    from pacgen.analysis import dask_engine

    monkeypatch.setattr(dask_engine, "CONNECT_TIMEOUT", "2s")
    rc = cli.main(["montecarlo", "paper_input", "--backend", "reference", "--runs", "2", "--steps", "1",
                   "--scheduler", f"tcp://127.0.0.1:{port}", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "cannot reach the Dask scheduler" in err and "Traceback" not in err


def test_ctrl_c_cancels_the_outstanding_chunks(paper_input, rti_dir, cluster):
    def interrupt(client):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        mc.run(paper_input, "rti", runs=RUNS, steps=STEPS, seed=SEED, directory=rti_dir,
               scheduler=cluster.scheduler_address, on_client=interrupt)
    with Client(cluster) as watcher:
        deadline = time.monotonic() + 30
        while any(watcher.processing().values()) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(watcher.processing().values()), "chunks still run after Ctrl-C"
        assert not [name for name in watcher.run_on_scheduler(lambda dask_scheduler: list(
            dask_scheduler.worker_plugins)) if name.startswith("pacgen-")], "the plugin was left behind"
