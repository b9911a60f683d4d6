"""Background builds of compiled packages (:mod:`torchdyn_arm.aot`): a worker process per missing package,
``python -m torchdyn_arm.workers JOB``, while the caller's eager code serves the calls.

The job (the kernel's module and name, its argument template and example tensors, the package path and the
inductor options) is ``torch.save``d next to the package. A lock file there, holding the worker's pid, keeps two
processes from building the same package; a lock whose process is gone is taken over. A worker outlives its
parent, so the next process finds the package built; a worker that fails leaves ``.err`` (its error) and
``.log``, and the next call of that signature raises the error (:mod:`torchdyn_arm.aot` then warns once and
stays eager).
"""

from __future__ import annotations

import contextlib
import importlib
import os
import subprocess
import sys
import time

import torch

__all__ = ["BACKGROUND_FLAG", "background_enabled", "foreground", "start", "forget", "lock_holder", "pending",
           "wait_for_builds"]

#: the environment variable that turns background builds off (``0``)
BACKGROUND_FLAG = "TORCHDYN_ARM_BACKGROUND_COMPILE"

_BUILDS: dict = {}  # package path -> the worker process building it (None: another process's worker)
_FOREGROUND = [0]  # depth of foreground() blocks
_YIELDED: list = []  # [the caller's intra-op threads, the count set] while this process's workers build


def background_enabled() -> bool:
    """Whether a missing package is built by a worker process while eager code serves the calls (module
    docstring): on unless ``TORCHDYN_ARM_BACKGROUND_COMPILE`` is ``0``, and never inside :func:`foreground`."""
    return (os.environ.get(BACKGROUND_FLAG, "1").lower() not in ("0", "false", "no", "off")
            and not _FOREGROUND[0])


@contextlib.contextmanager
def foreground():
    """Within this block every missing package is built before the call returns (machine images, CI, a job
    that would rather wait than run eagerly)."""
    _FOREGROUND[0] += 1
    try:
        yield
    finally:
        _FOREGROUND[0] -= 1


def lock_holder(lock: str) -> int | None:
    """The pid of the live process that holds ``lock``, or None (no lock, or its process is gone)."""
    try:
        with open(lock) as fh:
            text = fh.read().strip()
    except OSError:
        return None
    if not text:  # being written by the process that just created it, unless that was long ago
        with contextlib.suppress(OSError):
            if time.time() - os.path.getmtime(lock) < 10.0:
                return os.getpid()
        return None
    try:
        os.kill(int(text), 0)
        return int(text)
    except (OSError, ValueError):
        return None


def start(fn, template, tensors: list, path: str, label, options) -> None:
    """Have a worker process build ``path`` (once per process and path; not while another process's worker
    holds its lock). A worker that has ended without the package has failed: its error is raised here."""
    if path in _BUILDS:
        worker = _BUILDS[path]
        if worker is not None and worker.poll() is not None and not os.path.exists(path):
            del _BUILDS[path]
            _restore_threads()
            err = f"{path[:-4]}.err"
            message = open(err).read().strip() if os.path.exists(err) else f"exit status {worker.returncode}"
            raise RuntimeError(f"the background build of {fn.__name__} failed: {message[-600:]}")
        if worker is None and lock_holder(f"{path[:-4]}.lock") is None and not os.path.exists(path):
            del _BUILDS[path]  # the other process's worker is gone without the package: build it here
        return
    os.makedirs(os.path.dirname(path), exist_ok=True)
    lock = f"{path[:-4]}.lock"
    try:  # created exclusively: of two processes starting at once, one builds
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        if lock_holder(lock) is not None:
            _BUILDS[path] = None
            return
        with contextlib.suppress(OSError):
            os.remove(lock)  # its holder is gone: the next call takes the lock over
        return
    job = f"{path[:-4]}.{os.getpid()}.job"
    torch.save({"module": fn.__module__, "qualname": fn.__qualname__, "template": template, "label": label,
                "tensors": [t.detach().contiguous() for t in tensors], "path": path, "options": options}, job)
    print(f"torchdyn_arm: compiling {fn.__name__} for {label} in the background (eager code serves the calls "
          f"until the package is in {os.path.dirname(path)})", file=sys.stderr, flush=True)
    env = {**os.environ, BACKGROUND_FLAG: "0"}
    env["PYTHONPATH"] = os.pathsep.join(p for p in [*sys.path, env.get("PYTHONPATH", "")] if p)
    with open(f"{path[:-4]}.log", "w") as log:
        worker = subprocess.Popen([sys.executable, "-m", "torchdyn_arm.workers", job], stdout=log, stderr=log,
                                  stdin=subprocess.DEVNULL, start_new_session=True, env=env)
    with os.fdopen(fd, "w") as fh:
        fh.write(str(worker.pid))
    _BUILDS[path] = worker
    _yield_a_core()


def _yield_a_core() -> None:
    """While this process's workers build, its intra-op threads leave them a core: a compiler beside as many
    busy-waiting OpenMP threads as there are cores slows both several times over (a training loop's steps and
    the build alike). The count comes back when no worker of this process is building (:func:`forget`)."""
    n, cores = torch.get_num_threads(), os.cpu_count() or 1
    if _YIELDED or n < 2 or n < cores:
        return
    _YIELDED[:] = [n, max(1, cores - 1)]
    torch.set_num_threads(_YIELDED[1])


def _restore_threads() -> None:
    if _YIELDED and not any(w is not None and w.poll() is None for w in _BUILDS.values()):
        n, set_to = _YIELDED
        _YIELDED.clear()
        if torch.get_num_threads() == set_to:  # unless the caller has chosen a count of its own since
            torch.set_num_threads(n)


def forget(path: str) -> None:
    """Drop the record of ``path``'s build (its package is loaded); the intra-op threads come back once no
    worker of this process is building."""
    _BUILDS.pop(path, None)
    _restore_threads()


def pending() -> list:
    """Package paths that a worker process (of this process or another) is building now."""
    return [p for p, w in _BUILDS.items() if not os.path.exists(p) and (w is None or w.poll() is None)]


def wait_for_builds(timeout: float | None = None) -> bool:
    """Wait until this process's background builds have ended (at most ``timeout`` s); True if none is left."""
    end = None if timeout is None else time.monotonic() + timeout
    for worker in [w for w in _BUILDS.values() if w is not None]:
        try:
            worker.wait(None if end is None else max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            return False
    _restore_threads()
    return True


def _work(job_path: str) -> None:
    """The worker process: build the package a job file describes (``python -m torchdyn_arm.workers JOB``)."""
    from .aot import build  # the worker's one import of the compiler side

    job = torch.load(job_path, weights_only=False)
    path = job["path"]
    try:
        fn = importlib.import_module(job["module"])
        for part in job["qualname"].split("."):
            fn = getattr(fn, part)
        build(fn, job["template"], job["tensors"], path, job["label"], job["options"])
    except BaseException as exc:
        with open(f"{path[:-4]}.err", "w") as fh:
            fh.write(f"{type(exc).__name__}: {exc}")
        raise
    finally:
        for f in (job_path, f"{path[:-4]}.lock"):
            with contextlib.suppress(OSError):
                os.remove(f)


if __name__ == "__main__":  # run through the imported module: the job's templates unpickle into aot's placeholders
    importlib.import_module("torchdyn_arm.workers")._work(sys.argv[1])
