"""`dexbot batch` end to end on a real local Ray runtime: statuses, re-runs, a killed and an
interrupted run resumed, plan files that validate on their own, no Ray process left behind.

Each batch runs as a `dexbot batch` subprocess in a session of its own, with RAY_TMPDIR set to a
folder of this test module, so every Ray process it starts (the GCS, the raylet, the agents, the
worker actors) carries that folder in its environment and can be found afterwards. The sweeps
are short (drag_box_light, the first 12-24 frames, in-process validation).
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.e2e  # a real Ray runtime: `pytest -m "not e2e and not slow"` skips it

KF_Y = "trajectory.keyframes[1].position_m[1]"
STATUS_SWEEP = f"""\
name: statuses
task: drag_box_light
parameters:
  object.mass_kg: [0.05, 3.0]        # 3 kg: the grasp's torques exceed the caps (infeasible)
  {KF_Y}: [0.0110815, -0.0089185]    # 1 cm as planned; 3 cm: the box slides behind (invalid)
plan: {{frames: 24}}
validation: {{bus: inprocess}}
"""
RESUME_SWEEP = """\
name: resume
task: drag_box_light
parameters:
  object.mass_kg: [0.04, 0.05, 0.06]
  object.friction: [0.8, 0.9]
plan: {frames: 12}
"""
TIMEOUT_S = 600


@pytest.fixture(scope="module")
def ray_tmp():
    """A short RAY_TMPDIR (Ray's socket paths must stay under 108 characters)."""
    path = Path(tempfile.mkdtemp(prefix="dxr-", dir="/tmp"))
    yield path
    leftovers = ray_processes(path)
    for pid, _ in leftovers:  # ours: started by the batches of this module
        _kill(pid)
    shutil.rmtree(path, ignore_errors=True)


def ray_processes(tag: Path) -> list[tuple[int, str]]:
    """Live (not zombie) processes whose environment holds RAY_TMPDIR=tag."""
    needle = f"RAY_TMPDIR={tag}".encode()
    out = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            if needle not in (proc / "environ").read_bytes().split(b"\0"):
                continue
            state = (proc / "stat").read_text().rsplit(")", 1)[1].split()[0]
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if state != "Z":
            out.append((int(proc.name), cmd[:120]))
    return out


def _kill(pid: int) -> None:
    with contextlib.suppress(OSError):
        os.kill(pid, signal.SIGKILL)


def _env(ray_tmp: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    return {**env, "RAY_TMPDIR": str(ray_tmp), "MUJOCO_GL": "osmesa"}


def start_batch(sweep: Path, out: Path, ray_tmp: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "dexbot.cli", "batch", str(sweep), "-o", str(out), "--quiet",
         *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(ray_tmp),
        cwd=out.parent, start_new_session=True,
        # Ctrl-C as at a terminal, even where this test runs with SIGINT ignored
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def run_batch(sweep: Path, out: Path, ray_tmp: Path, *extra: str) -> subprocess.CompletedProcess:
    proc = start_batch(sweep, out, ray_tmp, *extra)
    stdout, stderr = proc.communicate(timeout=TIMEOUT_S)
    assert_no_ray_left(ray_tmp)
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)


def assert_no_ray_left(ray_tmp: Path) -> None:
    deadline = time.monotonic() + 120  # Ray ends its processes after the driver; a deadline
    # for clean-up on a loaded machine, not a speed
    while (left := ray_processes(ray_tmp)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not left, f"Ray processes left behind: {left}"


def records(out: Path) -> dict[str, dict]:
    path = out / "records.jsonl"
    if not path.is_file():
        return {}
    recs = {}
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        recs[rec["variant"]] = rec
    return recs


@pytest.fixture(scope="module")
def status_batch(tmp_path_factory, ray_tmp):
    root = tmp_path_factory.mktemp("batch")
    sweep = root / "statuses.yaml"
    sweep.write_text(STATUS_SWEEP)
    out = root / "out"
    result = run_batch(sweep, out, ray_tmp, "--workers", "2")
    return sweep, out, result


def test_a_sweep_runs_on_ray_with_each_status(status_batch):
    import pyarrow.parquet as pq

    _, out, result = status_batch
    assert result.returncode == 0, result.stderr[-2000:]
    table = pq.read_table(out / "index.parquet").to_pylist()
    by = {(r["object.mass_kg"], r[KF_Y]): r for r in table}
    assert len(table) == 4 == len(by)
    assert by[(0.05, 0.0110815)]["status"] == "ok"
    assert by[(0.05, -0.0089185)]["status"] == "invalid"
    assert by[(3.0, 0.0110815)]["status"] == "infeasible"
    assert by[(3.0, -0.0089185)]["status"] == "infeasible"
    ok, invalid, infeasible = (by[(0.05, 0.0110815)], by[(0.05, -0.0089185)],
                               by[(3.0, 0.0110815)])
    assert ok["max_pos_err_mm"] <= 5.0 and ok["dropped"] is False and ok["targets_met"]
    assert invalid["max_pos_err_mm"] > 5.0 and "max position error" in invalid["message"]
    assert "torque cap" in infeasible["message"] and infeasible["plan_file"] == ""
    assert infeasible["max_pos_err_mm"] is None
    assert {r["frames"] for r in (ok, invalid)} == {24}
    assert ok["contacts_initial"] == 3 and ok["contacts_added"] == 0 and ok["plan_time_s"] > 0
    assert ok["ray_version"] and ok["dexbot_version"] and ok["pyarrow_version"]
    assert len({r["worker"].rsplit(":", 1)[1] for r in table}) <= 2  # reused worker processes
    for r in (ok, invalid):
        assert (out / r["plan_file"]).is_file() and r["plan_file"] == f"plans/{r['variant']}.npz"
    assert sorted(p.name for p in (out / "plans").iterdir()) == sorted(
        f"{r['variant']}.npz" for r in (ok, invalid))
    rows = list(csv.DictReader((out / "index.csv").open()))
    assert [r["variant"] for r in rows] == [r["variant"] for r in table]
    assert [r["status"] for r in rows] == [r["status"] for r in table]
    assert (out / "success_map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "ok 1, infeasible 2, invalid 1, error 0" in result.stdout
    assert "Traceback" not in result.stderr


def test_the_workers_run_as_the_driver_does_and_time_each_phase(status_batch):
    """Ray starts its workers at niceness 15 and sets no BLAS thread variable: the actors'
    runtime environment makes them run at the niceness of the batch (this test's) with one
    BLAS/OpenMP thread, as their first variant's record shows; each record carries the
    variant's phase timings (wall and CPU) from its worker."""
    _, out, result = status_batch
    assert result.returncode == 0, result.stderr[-2000:]
    recs = records(out)
    firsts = [r for r in recs.values() if r["worker_variant"] == 1]
    assert firsts and all("environment" in r for r in firsts)
    assert all("environment" not in r for r in recs.values() if r["worker_variant"] > 1)
    for r in firsts:
        env = r["environment"]
        assert env["nice"] == os.nice(0), env
        assert env["OMP_NUM_THREADS"] == env["OPENBLAS_NUM_THREADS"] == "1", env
        assert all(pool.endswith(":1") for pool in env["threadpools"]), env
    for r in recs.values():
        t = r["timing"]
        phases = {"load", "plan"} | ({"output", "validate"} if r["plan_file"] else set())
        assert {k[:-2] for k in t if k.endswith("_s") and not k.endswith("_cpu_s")} >= {
            *phases, "total", "gc"}, t
        assert sum(t[f"{p}_s"] for p in phases) <= t["total_s"]
        assert t["started_at"] <= t["ended_at"] and t["total_cpu_s"] > 0
    ok = next(r for r in recs.values() if r["status"] == "ok")
    assert ok["timing"]["plan_s"] >= ok["plan_time_s"] > 0  # the phase holds the plan


def test_a_rerun_skips_every_variant_done(status_batch, ray_tmp):
    sweep, out, first = status_batch
    assert first.returncode == 0
    before = records(out)
    again = run_batch(sweep, out, ray_tmp)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "4 already done (skipped)" in again.stdout and "this run: 0 done" in again.stdout
    assert records(out) == before  # nothing redone, nothing rewritten


def test_plan_files_load_and_validate_on_their_own(status_batch, tmp_path):
    import pyarrow.parquet as pq

    _, out, result = status_batch
    assert result.returncode == 0
    table = pq.read_table(out / "index.parquet").to_pylist()
    for row in table:
        if not row["plan_file"]:
            continue
        r = subprocess.run(
            [sys.executable, "-m", "dexbot.cli", "validate", str(out / row["plan_file"]),
             "--bus", "inprocess"], capture_output=True, text=True, cwd=tmp_path,
            env={**os.environ, "MUJOCO_GL": "osmesa"}, timeout=TIMEOUT_S)
        assert r.returncode == (0 if row["status"] == "ok" else 1), r.stderr[-1500:]
        last = dict(kv.split("=") for kv in r.stdout.strip().splitlines()[-1].split())
        assert float(last["max_pos_err_mm"]) == pytest.approx(row["max_pos_err_mm"], abs=1e-3)


def _wait_for_records(out: Path, n: int, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + TIMEOUT_S
    while len(records(out)) < n:
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        assert time.monotonic() < deadline, "no variant finished"
        time.sleep(0.02)


def _one_worker_batch_past_its_first_variant(tmp_path: Path, ray_tmp: Path):
    sweep = tmp_path / "resume.yaml"
    sweep.write_text(RESUME_SWEEP)
    out = tmp_path / "out"
    proc = start_batch(sweep, out, ray_tmp, "--workers", "1")
    _wait_for_records(out, 1, proc)
    return sweep, out, proc


def test_a_killed_and_an_interrupted_run_resume_without_redoing(tmp_path, ray_tmp):
    # 1. killed outright (SIGKILL: no clean-up at all) after its first variant
    sweep, out, proc = _one_worker_batch_past_its_first_variant(tmp_path, ray_tmp)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=60)
    for pid, _ in ray_processes(ray_tmp):  # a killed driver strands Ray's agents; ours to end
        _kill(pid)
    first = records(out)
    assert 1 <= len(first) < 6
    plans = {v: (out / r["plan_file"]).read_bytes() for v, r in first.items()}
    # 2. Ctrl-C after one more variant: a clean stop, one line, exit 130
    proc = start_batch(sweep, out, ray_tmp, "--workers", "1")
    _wait_for_records(out, len(first) + 1, proc)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=TIMEOUT_S)
    assert proc.returncode == 130, stderr[-2000:]
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("dexbot batch: interrupted;") and "Traceback" not in stderr
    assert_no_ray_left(ray_tmp)
    second = records(out)
    assert len(second) < 6 and all(second[v] == first[v] for v in first)
    assert (out / "index.parquet").is_file()
    # 3. the rest
    done = run_batch(sweep, out, ray_tmp, "--workers", "1")
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"{6 - len(second)} done, {len(second)} already done" in done.stdout
    third = records(out)
    assert len(third) == 6 and all(third[v] == second[v] for v in second)
    assert all(r["status"] == "ok" for r in third.values()), [r["message"] for r in third.values()]
    for v, data in plans.items():
        assert (out / first[v]["plan_file"]).read_bytes() == data
    assert not list(out.rglob("*.partial"))


def test_a_lost_worker_is_replaced_and_its_variant_redone(tmp_path, ray_tmp):
    _, out, proc = _one_worker_batch_past_its_first_variant(tmp_path, ray_tmp)
    actors = [pid for pid, cmd in ray_processes(ray_tmp) if cmd.startswith("ray::VariantActor")]
    assert len(actors) == 1, ray_processes(ray_tmp)
    os.kill(actors[0], signal.SIGKILL)  # the worker process dies mid-variant
    stdout, stderr = proc.communicate(timeout=TIMEOUT_S)
    assert proc.returncode == 0, stderr[-2000:]
    assert_no_ray_left(ray_tmp)
    recs = records(out)
    assert len(recs) == 6 and all(r["status"] == "ok" for r in recs.values())
    assert len({r["worker"] for r in recs.values()}) == 2  # the replacement did the rest
    # the variant handed to the killed process (in flight, or sent to it after its death)
    assert sorted(r["attempts"] for r in recs.values()) == [1, 1, 1, 1, 1, 2]
    assert "1 variant(s) given to another worker after theirs died" in stdout
