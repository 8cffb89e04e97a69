"""The process pool of sweeps and discoveries leaves no workers behind when its parent is killed."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PARENT = """
import os, sys, time
from dem.studies import _process_pool
if __name__ == "__main__":
    pool = _process_pool(2)
    pids = [pool.submit(os.getpid).result(timeout=120) for _ in range(2)]
    pool.submit(time.sleep, 300)
    print(" ".join(map(str, sorted(set(pids)))), flush=True)
    time.sleep(300)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is gone for our purpose (its parent, the killed process, is not there to reap it)
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().split(")")[-1].split()[0] == "Z")


def test_workers_exit_when_the_parent_is_killed(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    proc = subprocess.Popen([sys.executable, str(script)], cwd=ROOT, stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        workers = [int(p) for p in proc.stdout.readline().split()]
        assert workers and all(_alive(p) for p in workers)
        proc.send_signal(signal.SIGKILL)  # no shutdown runs: the workers must notice by themselves
        proc.wait(timeout=10)
        deadline = time.monotonic() + 10
        while any(_alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(p) for p in workers), workers
    finally:
        if proc.poll() is None:
            proc.kill()


def test_the_study_pool_is_kept_between_calls_and_dropped_when_a_job_fails():
    """Every stage of a discovery reuses one pool (its start and its workers' kernel load are paid
    once); a job that raises drops it, so a broken pool is never used again."""
    import pytest
    from dem import studies
    studies._drop_shared_pool()
    first, _ = studies._pool_for(2, 2)
    again, threads = studies._pool_for(5, 2)
    assert again is first and threads == max(1, (os.cpu_count() or 1) // 2)
    assert list(studies._map_on_pool(max, 2, 2, [-5, 10 ** 6])) == [threads, 10 ** 6]  # max(x, threads)
    assert studies._pool_for(2, 2)[0] is first
    with pytest.raises(ValueError):
        list(studies._map_on_pool(int, 2, 2, ["not a number", "7"]))
    assert studies._SHARED_POOL["pool"] is None
    fresh, _ = studies._pool_for(2, 2)
    assert fresh is not first and list(studies._map_on_pool(max, 1, 2, [0])) == [os.cpu_count() or 1]
    studies._drop_shared_pool()


def test_a_stop_request_ends_the_pools_jobs_at_once():
    """should_stop is asked while the pool works: Stopped comes within a second, the workers running
    jobs are ended, and the next call gets a fresh pool."""
    import pytest
    from dem import studies
    from dem.errors import Stopped
    studies._drop_shared_pool()
    pool, _ = studies._pool_for(2, 2)
    workers, asked = set(), []

    def should_stop():  # the running workers' pids while it waits; yes at the fifth question
        workers.update(p.pid for p in pool._processes.values())
        asked.append(1)
        return len(asked) > 4

    t0 = time.monotonic()
    with pytest.raises(Stopped):
        list(studies._map_on_pool(_sleep_job, 4, 2, [60.0] * 4, should_stop=should_stop))
    assert time.monotonic() - t0 < 10 and len(asked) == 5
    assert workers and all(isinstance(p, int) for p in workers)
    assert studies._SHARED_POOL["pool"] is None
    deadline = time.monotonic() + 10
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(p) for p in workers)
    assert list(studies._map_on_pool(max, 1, 2, [0])) == [os.cpu_count() or 1]
    studies._drop_shared_pool()


def _sleep_job(seconds: float, threads: int) -> float:
    time.sleep(seconds)
    return seconds
