"""Compiled packages: a missing package is built by a background worker while eager code serves the calls, one
worker per package across processes, and a failed build leaves the process on eager code with a warning."""

import os
import time

import pytest
import torch

from torchdyn_arm import aot, workers


def tiny_kernel(x, h):
    """A kernel small enough to compile in seconds."""
    return x * h + 1.0, torch.sin(x)


def data_dependent_kernel(x):
    """A kernel export refuses: Python control flow on a tensor's value."""
    return x + 1.0 if float(x.sum()) > 0 else x - 1.0


@pytest.fixture
def background(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")
    monkeypatch.setenv("TORCHDYN_ARM_BACKGROUND_COMPILE", "1")
    monkeypatch.setenv("TORCHDYN_ARM_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(aot, "_BROKEN", [])  # a failure here must not switch the rest of the suite to eager
    monkeypatch.setattr(workers, "_BUILDS", {})
    return tmp_path


def test_a_missing_package_is_built_in_the_background_while_eager_code_serves(background):
    """The eager code serves while a worker builds; meanwhile the caller's intra-op threads leave the worker a
    core (as many busy-waiting threads as cores beside a compiler slowed a training loop ~40x) and come back."""
    x = torch.randn(3, 5, dtype=torch.float64)
    expected = tiny_kernel(x, 0.5)
    threads, cores = torch.get_num_threads(), os.cpu_count() or 1
    out = aot.call(tiny_kernel, "tiny", x, 0.5)  # returns at once: served by the eager code
    torch.testing.assert_close(out, expected, rtol=0, atol=0)
    assert not aot.is_built(tiny_kernel, x, 0.5) and len(aot.pending()) == 1
    assert torch.get_num_threads() == (max(1, cores - 1) if threads >= max(2, cores) else threads)
    run = aot.compiled(tiny_kernel, "tiny", x, 0.5)  # a hot loop's runner: eager until the package is there
    h = torch.tensor(0.5, dtype=torch.float64)
    torch.testing.assert_close(run([x, h]), expected, rtol=0, atol=0)
    aot.call(tiny_kernel, "tiny", x, 0.5)  # the same signature starts no second worker
    assert len(aot.pending()) == 1 and len(workers._BUILDS) == 1
    assert aot.wait_for_builds(timeout=300), "the background build did not finish in 300 s"
    assert torch.get_num_threads() == threads
    assert aot.is_built(tiny_kernel, x, 0.5) and not aot.pending()
    assert not [f for f in os.listdir(background) if f.endswith((".lock", ".job", ".err"))]
    torch.testing.assert_close(aot.call(tiny_kernel, "tiny", x, 0.5), expected)
    assert any(k[0] is tiny_kernel for k in aot._RUNNERS)  # now served by the package
    time.sleep(0.6)  # the runner looks for the package at most twice a second
    torch.testing.assert_close(run([x, h]), expected)
    assert any(p.startswith(str(background)) for p in aot._PACKAGES)


def test_a_package_another_process_builds_is_not_built_twice(background, monkeypatch):
    started = []
    monkeypatch.setattr(workers.subprocess, "Popen", lambda *a, **k: started.append(a) or pytest.fail("spawned"))
    x = torch.randn(2, 4, dtype=torch.float64)
    tensors: list = []
    template = aot._flatten((x, 0.25), tensors)
    path = aot._signature_path(tiny_kernel, template, aot._tensor_args(tensors), 2)
    with open(f"{path[:-4]}.lock", "w") as fh:
        fh.write(str(os.getpid()))  # a live process holds the lock
    torch.testing.assert_close(aot.call(tiny_kernel, "tiny", x, 0.25), tiny_kernel(x, 0.25))
    assert aot.pending() == [path] and workers._BUILDS[path] is None and not started


def test_a_failed_background_build_warns_and_stays_eager(background):
    x = torch.ones(3, 4, dtype=torch.float64)
    torch.testing.assert_close(aot.call(data_dependent_kernel, "bad", x), x + 1.0)
    assert aot.wait_for_builds(timeout=300)
    with pytest.warns(RuntimeWarning, match="the background build of data_dependent_kernel failed"):
        torch.testing.assert_close(aot.call(data_dependent_kernel, "bad", x), x + 1.0)
    assert not aot.compile_enabled()  # eager from now on in this process (the fixture restores it)


def test_batch_one_kernels_compile_at_their_optimization_level():
    """Inductor's kernel flags carry ``aot.BATCH1_OPT_LEVEL`` inside a batch-1 build and -O3 outside it and in a
    batched one: the hook exists in this torch (a torch without it would compile at -O3, minutes more)."""
    from torch._inductor import cpp_builder

    kernel_flags = lambda: cpp_builder._get_optimization_cflags("g++")[0]
    assert "O3" in kernel_flags()
    one, many = aot._options(1), aot._options(8)
    assert one["opt_level"] == aot.BATCH1_OPT_LEVEL and "opt_level" not in many
    with aot._kernel_opt_level(one["opt_level"]):
        flags, wrapper = kernel_flags(), cpp_builder._get_optimization_cflags("g++", min_optimize=True)[0]
    assert aot.BATCH1_OPT_LEVEL in flags and "O3" not in flags and "O3" not in wrapper
    with aot._kernel_opt_level(many.get("opt_level")):
        assert "O3" in kernel_flags()
    assert "O3" in kernel_flags()
