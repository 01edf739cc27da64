"""``gazegrasp evaluate`` as jobs: local spawn pool = one-process protocol, a real local Dask cluster = local pool,
a killed Dask worker, a broken / missing subject, resume after an interrupted run, variants side by side.

Two tiny synthetic subjects (3 tasks x 3 repetitions, ~1.3 min each; EMG only: the vision stack is tested in
test_learning_cli's slow test) and a 2 x 2 x 1 grid keep every job around a second. The Dask cluster is
``LocalCluster(processes=True)``: scheduler and 2 worker processes (each under a nanny) on 127.0.0.1, free ports,
no dashboard, workers declaring ``MEM`` so jobs request memory.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from peers.cli import main

GRID = {"lams": [2.0**-10, 2.0**-6], "gammas": [[2.0**-12, 2.0**-10], [2.0**-17]], "weights": [1.0]}
TIMING_KEYS = {"times_s", "timing_s"}


def strip_timing(o):
    if isinstance(o, dict):
        return {k: strip_timing(v) for k, v in o.items() if k not in TIMING_KEYS}
    if isinstance(o, list):
        return [strip_timing(v) for v in o]
    return o


def numbers(report: dict) -> dict:
    """Everything in a report that is a result (not a time, a count of reused jobs or a path)."""
    return strip_timing({k: report[k] for k in ("subjects", "summary", "tables", "failed", "comparison")})


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    from sim_sources import generate_subject, save_recording

    root = tmp_path_factory.mktemp("subjects")
    for i, sid in enumerate(("S001", "S002")):
        save_recording(generate_subject(sid, seed=11 + i, tasks=(0, 9, 48), repetitions=3), root / sid)
    grid = root.parent / "grid.json"
    grid.write_text(json.dumps(GRID))
    return root


def _args(data: Path, out: Path, *extra: str) -> list[str]:
    return ["evaluate", "--data", str(data), "--out", str(out), "--grid", str(data.parent / "grid.json"),
            "--no-vision", "--threads", "1", "--json", *extra]


@pytest.fixture(scope="module")
def local_run(data_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    t0 = time.perf_counter()
    code = main(_args(data_dir, out, "--workers", "2"))
    seconds = time.perf_counter() - t0
    assert code == 0
    return json.loads((out / "report.json").read_text()), out, seconds


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  host="127.0.0.1", scheduler_port=0, resources={"MEM": 4e9}) as c, \
            distributed.Client(c.scheduler_address) as client:
        yield c.scheduler_address, client


def test_local_pool_equals_the_one_process_protocol(data_dir, local_run):
    from edge.datasets import recording_samples
    from edge.evaluation import TrainParams, evaluate_samples
    from edge.json_values import json_safe
    from peers.runtime.training import grid_by_name
    from sim_sources import load_recording
    from tests.learning_util import one_torch_thread  # noqa: F401

    report, out, _ = local_run
    assert set(report["subjects"]) == {"S001", "S002"} and report["failed"] == {}
    assert report["jobs"]["total"] == 2 * (1 + 3) and report["jobs"]["run"] == 8
    assert report["synthetic"] is True and "not a reproduction" in report["note"]
    params = TrainParams(grid=grid_by_name(str(data_dir.parent / "grid.json")))
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)  # the jobs ran with --threads 1
    try:
        rec = load_recording(data_dir, "S002")
        today = evaluate_samples(recording_samples(rec, params.dataset), params)
    finally:
        torch.set_num_threads(n)
    today = json.loads(json.dumps(json_safe(today)))
    entry = {k: v for k, v in report["subjects"]["S002"].items()
             if k not in ("n_fixations", "backbone", "n_samples", "has_visual_fraction")}
    assert strip_timing(entry) == strip_timing(today)
    # tables: per-subject rows and pooled rows agree with the entries
    rows = [r for r in report["tables"]["per_subject"] if r["classifier"] == "EMG"]
    assert {r["subject"]: r["accuracy"] for r in rows} == {
        s: e["classifiers"]["EMG"]["accuracy"] for s, e in report["subjects"].items()}
    pooled = next(r for r in report["tables"]["pooled"] if r["classifier"] == "EMG")
    assert pooled["n_subjects"] == 2
    assert pooled["accuracy"]["mean"] == pytest.approx(np.mean([r["accuracy"] for r in rows]))
    assert {"accuracy.png", "mer_delay_k.png", "normalized_error.png"} <= set(report["figures"])
    assert (out / "mer_delay_k.png").read_bytes()[:4] == b"\x89PNG"
    assert len(list((out / "jobs" / "split").glob("*.json"))) == 6


def test_dask_cluster_gives_the_local_numbers(data_dir, local_run, cluster, tmp_path, capsys):
    address, client = cluster
    out = tmp_path / "dask"
    t0 = time.perf_counter()
    assert main(_args(data_dir, out, "--scheduler", address)) == 0
    seconds = time.perf_counter() - t0
    report = json.loads(capsys.readouterr().out)
    assert report["jobs"]["executor"].startswith("Dask cluster") and report["jobs"]["run"] == 8
    assert numbers(report) == numbers(local_run[0])
    print(f"2 subjects: Dask cluster (2 workers) {seconds:.1f} s, local pool (2 workers) {local_run[2]:.1f} s")


def test_killed_dask_worker_job_is_rerun(data_dir, local_run, cluster, tmp_path):
    address, client = cluster
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen([sys.executable, "-m", "peers.cli", *_args(data_dir, out, "--scheduler", address)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, start_new_session=True)
    try:
        pids = client.run(os.getpid)
        victim = None
        deadline = time.monotonic() + 600
        while victim is None and time.monotonic() < deadline and proc.poll() is None:
            busy = {w: ts for w, ts in client.processing().items() if any("run_job" in str(t) for t in ts)}
            split_busy = [w for w in busy if list((out / "jobs" / "prepare").glob("*.npz"))]
            if split_busy:
                victim = split_busy[0]
                os.kill(pids[victim], signal.SIGKILL)  # mid-job: a worker process, not the nanny
            time.sleep(0.05)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert victim is not None, "no worker was ever busy with a job"
    assert proc.returncode == 0, stderr.decode()[-2000:]
    report = json.loads(stdout)
    assert numbers(report) == numbers(local_run[0])
    client.wait_for_workers(2, timeout=60)  # the nanny restarted the killed worker


def test_broken_and_missing_subjects_fail_with_a_reason(data_dir, local_run, tmp_path, capsys):
    data = tmp_path / "data"
    data.mkdir()
    os.symlink(data_dir / "S001", data / "S001")
    shutil.copytree(data_dir / "S002", data / "S002")
    labels = data / "S002" / "labels.npz"
    labels.write_bytes(labels.read_bytes()[:1000])  # truncated
    (tmp_path / "grid.json").write_text(json.dumps(GRID))
    out = tmp_path / "out"
    # a subject that is not in the data is the user's error: one line naming those there, before any work
    assert main(_args(data, out, "--workers", "2", "--subjects", "S001", "S002", "S404")) == 2
    assert "no subject 'S404'" in capsys.readouterr().err and not out.exists()
    assert main(_args(data, out, "--workers", "2", "--subjects", "S001", "S002")) == 1
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert list(report["subjects"]) == ["S001"]
    assert set(report["failed"]) == {"S002"}
    assert "labels.npz" in report["failed"]["S002"] and "RecordingError" in report["failed"]["S002"]
    assert "S002 failed" in captured.err
    s1 = report["subjects"]["S001"]["classifiers"]
    assert strip_timing(s1) == strip_timing(local_run[0]["subjects"]["S001"]["classifiers"])
    # a rerun retries the failed subjects (failures are not stored) and reuses the rest
    shutil.copy(data_dir / "S002" / "labels.npz", labels)
    assert main(_args(data, out, "--workers", "1", "--subjects", "S001", "S002")) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["failed"] == {} and report["jobs"]["reused"] == 4 and report["jobs"]["run"] == 4


def test_resume_after_an_interrupted_run(data_dir, local_run, tmp_path, capsys):
    out = tmp_path / "resume"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen([sys.executable, "-m", "peers.cli", *_args(data_dir, out, "--workers", "1",
                                                                      "--subjects", "S001")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, start_new_session=True)
    try:
        deadline = time.monotonic() + 600  # generous: a loaded shared machine is 10-20x slower
        while (not list((out / "jobs" / "split").glob("*.json")) and time.monotonic() < deadline
               and proc.poll() is None):
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the command and its pool's worker, mid-run
        proc.wait()
    stored = len(list((out / "jobs" / "split").glob("*.json")))
    assert 1 <= stored < 3, "interrupted before the end"
    assert main(_args(data_dir, out, "--workers", "1", "--subjects", "S001")) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["jobs"]["reused"] == 1 + stored and report["jobs"]["run"] == 3 - stored
    assert strip_timing(report["subjects"]["S001"]) == strip_timing(local_run[0]["subjects"]["S001"])


def test_variants_side_by_side_with_paired_differences(data_dir, local_run, tmp_path, capsys):
    out = tmp_path / "variants"
    shutil.copytree(local_run[1] / "jobs", out / "jobs")  # the reference variant's jobs are all stored
    grid2 = tmp_path / "grid2.json"
    grid2.write_text(json.dumps({**GRID, "lams": [2.0**-4]}))
    assert main(_args(data_dir, out, "--workers", "2", "--variant", "ref=", "--variant",
                      f"lam4=--grid {grid2}", "--variant", "same=--eta 2")) == 0  # eta 2 is the default
    report = json.loads(capsys.readouterr().out)
    assert report["jobs"]["reused"] == 2 + 6 and report["jobs"]["run"] == 6  # prepares shared, ref reused
    assert strip_timing(report["subjects"]) == strip_timing(local_run[0]["subjects"])
    assert list(report["variants"]) == ["ref", "lam4", "same"]
    assert report["variants"]["same"]["subjects"] == report["variants"]["ref"]["subjects"]  # the same jobs
    assert report["comparison"]["variants"]["same"]["classifiers"]["EMG"]["accuracy"]["max"] == 0.0
    cmp = report["comparison"]
    assert cmp["reference"] == "ref"
    acc = cmp["variants"]["lam4"]["classifiers"]["EMG"]["accuracy"]
    for s in ("S001", "S002"):
        a = report["variants"]["ref"]["subjects"][s]["classifiers"]["EMG"]["accuracy"]
        b = report["variants"]["lam4"]["subjects"][s]["classifiers"]["EMG"]["accuracy"]
        assert acc["per_subject"][s] == pytest.approx(b - a)
    assert acc["n"] == 2 and acc["n_better"] + acc["n_worse"] <= 2
    assert "variants.png" in report["figures"] and "variants/lam4/accuracy.png" in report["figures"]
    assert (out / "variants.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("variant, message", [("x=--bogus 1", "unrecognized"), ("bad name=", "NAME=OPTIONS"),
                                              ("g=--grid nope", "unknown grid")])
def test_bad_variant_is_a_usage_error(data_dir, tmp_path, capsys, variant, message):
    assert main(_args(data_dir, tmp_path / "o", "--variant", variant)) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def _pool_workers(pid: int) -> list[int]:
    """The spawn pool's worker processes among ``pid``'s children (not its resource tracker)."""
    try:
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return []
    out = []
    for c in children:
        try:
            cmd = Path(f"/proc/{c}/cmdline").read_bytes().replace(b"\0", b" ")
        except OSError:
            continue
        if b"spawn_main" in cmd and b"resource_tracker" not in cmd:
            out.append(int(c))
    return out


@pytest.mark.slow
def test_killed_local_pool_worker_job_is_rerun(data_dir, local_run, tmp_path):
    """A local pool worker killed mid-job: the broken pool is replaced and its jobs rerun (~15 s)."""
    out = tmp_path / "killed-local"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen([sys.executable, "-m", "peers.cli", *_args(data_dir, out, "--workers", "2")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, start_new_session=True)
    killed = None
    try:
        deadline = time.monotonic() + 600
        while killed is None and time.monotonic() < deadline and proc.poll() is None:
            workers = _pool_workers(proc.pid)
            if workers and list((out / "jobs" / "prepare").glob("*.npz")):
                killed = workers[0]
                os.kill(killed, signal.SIGKILL)
            time.sleep(0.05)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert killed is not None, "no pool worker found"
    assert proc.returncode == 0, stderr.decode()[-2000:]
    report = json.loads(stdout)
    assert report["jobs"]["retried"] >= 1
    assert numbers(report) == numbers(local_run[0])


def test_local_pool_default_is_two_threads_per_job(monkeypatch):
    """Default pool: half as many workers as CPUs, each job with CPUs / workers threads (module doc of
    peers.evaluation.exec: the jobs are memory-bound, one 2-thread job beat two 1-thread jobs 1.5x)."""
    from peers.evaluation.exec import LocalPool

    for cpus, workers, threads in [(1, 1, 1), (2, 1, 2), (3, 1, 3), (8, 4, 2)]:
        monkeypatch.setattr(os, "cpu_count", lambda c=cpus: c)
        pool = LocalPool()
        try:
            assert (pool.workers, pool.default_threads) == (workers, threads)
        finally:
            pool.close()
    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    pool = LocalPool(3)
    assert (pool.workers, pool.default_threads) == (3, 2)
    pool.close()
