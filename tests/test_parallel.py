"""Kernels split between the job's threads, and the methods that use them in forked children."""

import os
import signal
import threading

import numpy as np
import pytest

from tests.meshes import bumpy_sphere
from workers.geometry.connectivity import unique_edges, vertex_adjacency
from workers.parallel import over_ranges
from workers.saliency import get
from workers.saliency.global_rarity import _pair_distances
from workers.saliency.global_rarity_descriptor import height_descriptor
from workers.saliency.local_global import local_saliency


@pytest.mark.parametrize(("threads", "count", "min_rows", "ranges"),
                         [("1", 100, 1, 1), ("2", 100, 1, 2), ("4", 100, 1, 4),
                          ("4", 100, 30, 3), ("2", 100, 60, 1), ("3", 0, 1, 1)])  # fmt: skip
def test_every_row_once_in_one_range_per_thread(monkeypatch, threads, count, min_rows, ranges):
    monkeypatch.setenv("SALIENCE_THREADS", threads)
    seen = np.zeros(count, dtype=int)
    calls, names = [], set()

    def kernel(lo, hi):
        seen[lo:hi] += 1
        calls.append((lo, hi))
        names.add(threading.current_thread().name)

    over_ranges(count, kernel, min_rows)
    assert len(calls) == ranges
    np.testing.assert_array_equal(seen, 1)
    if ranges > 1:
        assert threading.current_thread().name not in names  # ran on the pool's threads


def test_ranges_reuse_the_pool_and_a_nested_call_runs_in_its_own_thread(monkeypatch):
    monkeypatch.setenv("SALIENCE_THREADS", "2")
    names = []
    for _ in range(3):
        over_ranges(10, lambda lo, hi: names.append(threading.current_thread().name))
    assert len(names) == 6 and len(set(names)) <= 2  # the same two threads every time

    inner = np.zeros(20, dtype=int)

    def outer(lo, hi):  # calls over_ranges from a pool thread: no wait on the pool
        over_ranges(20, lambda a, b: np.add.at(inner, np.arange(a, b), 1))

    done = threading.Event()
    runner = threading.Thread(target=lambda: (over_ranges(2, outer), done.set()), daemon=True)
    runner.start()
    assert done.wait(30), "a nested over_ranges waited on its own pool"
    np.testing.assert_array_equal(inner, 2)  # each of the two outer ranges ran all rows


def _die_in(seconds):
    """In a forked child: be killed after ``seconds``, so that a hang fails the test
    instead of stalling it (pytest-timeout's SIGALRM handler would only run between
    Python bytecodes, never inside a hung native call)."""
    signal.signal(signal.SIGALRM, signal.SIG_DFL)
    signal.alarm(seconds)


def _threaded_kernels(mesh):
    """Every kernel that runs on over_ranges: global rarity's pair distances, the
    height descriptor's frames and rasterised maps, local_global's Algorithm 1."""
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    edges = unique_edges(f)
    desc = height_descriptor(v, f, l_fraction=0.02)
    dist = _pair_distances(desc, edges[:, 0], desc, edges[:, 1])
    local = local_saliency(vertex_adjacency(f, len(v))).saliency
    return {"descriptor": desc, "pair distances": dist, "local saliency": local}


def test_threaded_kernels_give_the_same_values_on_one_and_two_threads_and_after_fork(
        monkeypatch):  # fmt: skip
    # Job runners fork a child per job. numba's prange loops (GNU OpenMP here) killed
    # a child forked after its parent had run one: these kernels must survive that.
    mesh = bumpy_sphere(4)  # 2,562 vertices
    monkeypatch.setenv("SALIENCE_THREADS", "1")
    one = _threaded_kernels(mesh)
    monkeypatch.setenv("SALIENCE_THREADS", "2")
    two = _threaded_kernels(mesh)
    for name in one:
        np.testing.assert_array_equal(one[name], two[name], err_msg=name)
    pid = os.fork()
    if pid == 0:  # the child: exit 0 only if it computes the same values
        _die_in(120)
        again = _threaded_kernels(mesh)
        os._exit(0 if all(np.array_equal(again[k], two[k]) for k in two) else 1)
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0, status


def test_methods_with_threads_or_openmp_run_in_a_child_forked_after_the_parent_ran_them():
    # scikit-learn's k-means (local_global's pooling, global_rarity's clusters) runs
    # GNU OpenMP teams unless limited to one thread; a child forked after a team ran
    # hung in its next one.
    mesh = bumpy_sphere(4)
    names = ("global_rarity", "local_global")
    maps = {n: get(n).compute(mesh, get(n).params()).values for n in names}
    pid = os.fork()
    if pid == 0:
        _die_in(120)
        same = all(np.array_equal(get(n).compute(mesh, get(n).params()).values, maps[n])
                   for n in names)
        os._exit(0 if same else 1)
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0, status
