"""A training worker whose parent is killed stops (tests the initializer of the
demo's, ablation's and benchmark's process pools)."""
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

#: The parent: a one-worker spawn pool with the initializer, whose task writes
#: its pid, then waits; the parent prints the pid and waits for the kill.
PARENT = textwrap.dedent("""
    import multiprocessing as mp, os, sys, time
    from concurrent.futures import ProcessPoolExecutor
    from org_pyg.train.workers import run_in_worker, worker_initializer

    def task(flag):
        import os
        try:
            open(flag + ".pid", "w").write(str(os.getpid()))
            while True:
                time.sleep(0.05)
        except KeyboardInterrupt:  # what the trainer sees: it saves and stops
            open(flag + ".interrupted", "w").write("yes")
            raise

    if __name__ == "__main__":
        pool = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"),
                                   initializer=worker_initializer, initargs=(os.getpid(),))
        pool.submit(run_in_worker, task, sys.argv[1])
        time.sleep(600)
""")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie has exited
        return f.read().split()[2] != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_worker_stops_when_its_parent_is_killed(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    flag = str(tmp_path / "worker")
    parent = subprocess.Popen([sys.executable, str(script), flag])
    try:
        deadline = time.time() + 60
        while not os.path.exists(flag + ".pid"):
            assert time.time() < deadline, "the worker did not start"
            assert parent.poll() is None, "the parent exited"
            time.sleep(0.1)
        time.sleep(0.2)
        worker = int(open(flag + ".pid").read())
        assert _alive(worker)
        parent.send_signal(signal.SIGKILL)  # no cleanup of its own
        parent.wait()
        deadline = time.time() + 20  # well before the 60 s grace: ended by run_in_worker
        while _alive(worker):
            assert time.time() < deadline, "the orphaned worker is still running"
            time.sleep(0.1)
        assert open(flag + ".interrupted").read() == "yes"  # stopped as by Ctrl-C
    finally:
        if parent.poll() is None:
            parent.kill()


def test_a_parent_gone_before_the_watch_starts_is_noticed():
    """Given the pid the parent had, the watch sees at once that the process's parent
    is another one (the parent exited before the worker's initializer ran)."""
    code = textwrap.dedent("""
        import os, time
        from org_pyg.train.workers import stop_with_parent
        try:
            stop_with_parent(poll=0.05, grace=30, parent=os.getppid() + 1000000)
            time.sleep(20)
            print("not interrupted")
        except KeyboardInterrupt:
            print("interrupted")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.stdout.strip() == "interrupted", out.stderr
